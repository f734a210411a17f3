"""Golden-image assertions for a project's own tests (pytest or any runner that reports AssertionError).

.. code-block:: python

    from clsdf.render import Renderer
    from clsdf.scene import Scene
    from clsdf.testing import assert_frame_matches

    def test_lobby():
        r = Renderer(Scene.load("scenes/lobby.toml"), width=320, height=180)
        frame = r.render(("color", "depth", "normal", "id"))
        assert_frame_matches(frame, "tests/golden/lobby.exr", footprint=r.camera().footprint,
                             flip=0.02, depth_px_p99=1.0)

Budgets are keyword arguments named as :data:`clsdf.metrics.METRICS` (``psnr`` a lower bound in dB, the rest
upper bounds). A failed check raises AssertionError naming every failed metric with its value and budget, and
leaves the rendered frame and FLIP's heat map beside the golden (``lobby_actual.exr``, ``lobby_err.png``;
``artifacts=DIR`` or ``CLSDF_ARTIFACTS`` puts them elsewhere) for CI to keep. ``update=True`` (or
``CLSDF_UPDATE_GOLDEN=1`` in the environment) writes the golden instead, atomically.
"""

from __future__ import annotations

import os
from pathlib import Path

from . import gate, metrics
from .errors import UserError, choices


def _env_flag(name: str) -> bool:
    return os.environ.get(name, "").strip().lower() in ("1", "true", "yes", "on")


def assert_frame_matches(
    frame,
    golden: str | os.PathLike,
    *,
    footprint: float | None = None,
    update: bool | None = None,
    artifacts: str | os.PathLike | None = None,
    hint: str = "",
    **budgets: float,
) -> dict[str, float]:
    """Assert that ``frame`` matches the golden image within every budget.

    Parameters
    ----------
    frame : clsdf.render.Frame
        The render; geometry budgets need its ``depth`` (and ``normal``, ``id``) AOVs and an EXR golden.
    golden : path of the golden image (``.exr`` with AOVs and footprint, or an 8-bit format: colour only)
    footprint : the camera's radians per pixel (``Renderer.camera().footprint``) for ``depth_px_*``; default
        the golden's ``clsdf:footprint``
    update : write the golden from ``frame`` instead of checking (default: ``CLSDF_UPDATE_GOLDEN``)
    artifacts : directory for the failure artifacts (default: ``CLSDF_ARTIFACTS``, else beside the golden)
    hint : appended to failure messages (how this project regenerates its goldens)
    **budgets : ``metric=value``, at least one unless updating

    Returns
    -------
    The measured metrics (``{}`` after an update).

    Raises
    ------
    AssertionError
        a budget is exceeded, the sizes differ, or the golden is missing
    ValueError
        an unknown metric, or one these images cannot give (``normal_deg_p99`` against a PNG)
    """
    bad = [k for k in budgets if k not in metrics.METRICS]
    if bad:
        raise ValueError(
            f"assert_frame_matches: unknown metric {', '.join(bad)}; expected: {choices(metrics.METRICS)}"
        )
    golden = Path(golden)
    if update is None:
        update = _env_flag("CLSDF_UPDATE_GOLDEN")
    tail = f"; {hint}" if hint else ""
    if update:
        golden.parent.mkdir(parents=True, exist_ok=True)
        gate.write_golden(golden, frame, footprint)
        return {}
    if not budgets:
        raise ValueError("assert_frame_matches: give at least one budget, e.g. flip=0.02")
    if not golden.is_file():
        raise AssertionError(f"{golden} is missing; write it with update=True or CLSDF_UPDATE_GOLDEN=1{tail}")
    where = artifacts if artifacts is not None else os.environ.get("CLSDF_ARTIFACTS") or None
    if where is not None:
        Path(where).mkdir(parents=True, exist_ok=True)
    actual, heat = gate.artifact_paths(golden, where)
    want = gate.read_images(golden)
    h, w = want.color.shape[:2]
    if (h, w) != (frame.height, frame.width):
        gate.write_golden(actual, frame, footprint)
        raise AssertionError(
            f"{golden} is {w}x{h}, the frame {frame.width}x{frame.height} (this render: {actual}){tail}"
        )
    m, fmap = gate.measure(gate.frame_images(frame, footprint), want)
    try:
        checks = gate.check_budgets(m, dict(budgets), where=f"{golden}: ")
    except UserError as exc:
        raise ValueError(str(exc)) from None
    if not all(c.ok for c in checks):
        from .image import write_image

        gate.write_golden(actual, frame, footprint)
        write_image(heat, metrics.heatmap(fmap, vmax=1.0))
        raise AssertionError(
            f"{golden}: {gate.verdict_line(checks)} (this render: {actual}, FLIP heat map: {heat}){tail}"
        )
    return m


__all__ = ["assert_frame_matches"]
