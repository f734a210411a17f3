"""Image regression gates: error budgets on a frame against a golden image, with a verdict.

A *budget* is ``{metric: value}`` over the names of :data:`clsdf.metrics.METRICS`: ``psnr`` is a lower bound
(dB), every other metric an upper bound. A budget holds when the measured value is within it (equal counts as
within); a NaN measurement (say, ``depth_px_p99`` where no pixel is hit in both frames) never holds.

A *golden* is an image file: ``.exr`` holds linear colour plus the ``depth``, ``normal`` and ``id`` AOVs and the
camera's pixel footprint (header attribute ``clsdf:footprint``, radians per pixel per unit of t), so geometry
budgets in pixel footprints apply; ``.png`` (and the other 8-bit formats) hold colour only.

Used by ``clsdf compare --max-error``, ``clsdf render --check`` and :func:`clsdf.testing.assert_frame_matches`.
"""

from __future__ import annotations

import math
import os
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from . import metrics
from .errors import UserError, choices

FOOTPRINT_ATTR = "clsdf:footprint"
GOLDEN_AOVS = ("depth", "normal", "id")


@dataclass(frozen=True)
class Check:
    """One budget against its measurement."""

    metric: str
    value: float
    budget: float
    bound: str  # "max" (the value may not exceed the budget) or "min" (psnr: may not fall below)
    ok: bool

    def text(self) -> str:
        op = ("<=" if self.ok else ">") if self.bound == "max" else (">=" if self.ok else "<")
        return f"{self.metric} = {self.value:.6g} {op} {self.budget:g}"


@dataclass
class Images:
    """What is compared: (H, W, 3) float32 sRGB-encoded colour in [0, 1], the AOVs held, the footprint."""

    color: np.ndarray
    aovs: dict[str, np.ndarray]
    footprint: float | None = None


def parse_budgets(items: list[str], option: str = "--max-error") -> dict[str, float]:
    """``["flip=0.05", "psnr=35"]`` as ``{"flip": 0.05, "psnr": 35.0}``; a UserError names a bad item."""
    out = {}
    for it in items:
        if "=" not in it:
            raise UserError(f"{option} {it!r}: expected METRIC=VALUE, e.g. {option} flip=0.05")
        k, v = (s.strip() for s in it.split("=", 1))
        if k not in metrics.METRICS:
            raise UserError(f"{option} {k}: unknown metric; expected one of: {choices(metrics.METRICS)}")
        try:
            out[k] = float(v)
        except ValueError:
            raise UserError(f"{option} {k}={v!r}: expected a number") from None
        if math.isnan(out[k]):
            raise UserError(f"{option} {k}={v!r}: expected a number, not NaN")
    return out


def check_budgets(m: dict[str, float], budgets: dict[str, float], where: str = "") -> list[Check]:
    """Each budget against ``m``; a budget on a metric these images cannot give is a UserError."""
    missing = [k for k in budgets if k not in m]
    if missing:
        have = [k for k in metrics.METRICS if k in m]
        why = "" if "depth_rel_p99" not in m or "depth_px_p99" in m else " (depth_px_* needs the footprint)"
        raise UserError(
            f"{where}{', '.join(missing)}: not measured for these images{why}; measured: {', '.join(have)}"
        )
    out = []
    for k, b in budgets.items():
        v = float(m[k])
        lower_is_better = metrics.METRICS[k][1]
        ok = not math.isnan(v) and (v <= b if lower_is_better else v >= b)
        out.append(Check(k, v, b, "max" if lower_is_better else "min", ok))
    return out


def verdict_line(checks: list[Check]) -> str:
    """One line: ``FAIL: flip = 0.083 > 0.05, ...`` naming every failed budget, or ``ok: ...`` naming all."""
    bad = [c for c in checks if not c.ok]
    if bad:
        return "FAIL: " + ", ".join(c.text() for c in bad)
    return f"ok: {len(checks)} budget{'s hold' if len(checks) != 1 else ' holds'}" + (
        " (" + ", ".join(c.text() for c in checks) + ")" if checks else ""
    )


def measure(test: Images, ref: Images) -> tuple[dict[str, float], np.ndarray]:
    """Metrics of ``test`` against ``ref`` and FLIP's (H, W) error map.

    Colour gives ``psnr`` and ``flip``; ``depth`` in both gives the depth (``depth_rel_*`` always,
    ``depth_px_*`` when a footprint is known: the test's, else the reference's) and silhouette metrics, and
    ``normal``/``id`` in both add theirs.
    """
    if test.color.shape[:2] != ref.color.shape[:2]:
        raise ValueError(f"image sizes differ: {test.color.shape[:2]} and {ref.color.shape[:2]}")
    m: dict[str, float] = {"psnr": metrics.psnr(test.color, ref.color)}
    try:
        fmean, fmap = metrics.flip(test.color, ref.color)
    except ImportError as exc:  # flip-evaluator is the perf extra's
        raise UserError(str(exc)) from None
    m["flip"] = fmean
    if "depth" in test.aovs and "depth" in ref.aovs:
        fp = test.footprint if test.footprint is not None else ref.footprint
        common = {k: v for k, v in test.aovs.items() if k in ref.aovs}
        g = metrics.geometry_metrics(common, {k: ref.aovs[k] for k in common}, fp or 1.0)
        if fp is None:
            g = {k: v for k, v in g.items() if not k.startswith("depth_px")}
        m.update(g)
    return m, fmap


def _srgb(color: np.ndarray) -> np.ndarray:
    from .image import linear_to_srgb8

    return linear_to_srgb8(np.asarray(color)[..., :3]).astype(np.float32) / 255.0


def frame_images(frame, footprint: float | None = None) -> Images:
    """A :class:`clsdf.render.Frame` as :class:`Images` (its colour encoded to 8-bit sRGB, as a PNG holds)."""
    aovs = {k: np.asarray(frame.aovs[k]) for k in GOLDEN_AOVS if k in frame.aovs}
    return Images(_srgb(frame.color), aovs, footprint)


def read_images(path: str | os.PathLike) -> Images:
    """An image file as :class:`Images`: EXR colour is encoded to 8-bit sRGB first; AOV channels and the
    ``clsdf:footprint`` attribute are read where present."""
    import OpenImageIO as oiio

    from .image import read_image

    p = Path(path)
    img, names = read_image(p)
    idx = [names.index(c) for c in ("R", "G", "B") if c in names]
    if len(idx) != 3:
        idx = list(range(min(3, img.shape[2])))
    c = img[..., idx]
    if c.shape[2] == 1:
        c = np.repeat(c, 3, axis=2)
    exr = p.suffix.lower() == ".exr"
    # 8-bit files: the same float32 values as a frame's encoding (k / 255), so equal images compare equal
    color = _srgb(c) if exr else np.round(c * 255.0).astype(np.uint8).astype(np.float32) / 255.0
    aovs: dict[str, np.ndarray] = {}
    if "depth" in names:
        aovs["depth"] = img[..., names.index("depth")]
    if all(f"normal.{a}" in names for a in "XYZ"):
        aovs["normal"] = np.stack([img[..., names.index(f"normal.{a}")] for a in "XYZ"], -1)
    if "id" in names:
        aovs["id"] = np.rint(img[..., names.index("id")]).astype(np.int64)
    footprint = None
    if exr:
        inp = oiio.ImageInput.open(str(p))
        try:
            v = inp.spec().getattribute(FOOTPRINT_ATTR)
        finally:
            inp.close()
        if isinstance(v, int | float) and v > 0:
            footprint = float(v)
    return Images(color, aovs, footprint)


def write_golden(path: str | os.PathLike, frame, footprint: float | None) -> Path:
    """Write ``frame`` as a golden image, atomically (a temporary name beside it, then a rename).

    EXR: linear colour, the frame's ``depth``/``normal``/``id`` AOVs and the footprint attribute; 8-bit
    formats: colour.
    """
    from .image import write_image

    p = Path(path)
    if p.suffix.lower() != ".exr":
        return write_image(p, frame.color)
    aovs = {k: frame.aovs[k] for k in GOLDEN_AOVS if k in frame.aovs}
    attrs = {FOOTPRINT_ATTR: float(footprint)} if footprint else None
    return write_image(p, frame.color, aovs, attrs)


def artifact_paths(
    golden: str | os.PathLike, directory: str | os.PathLike | None = None
) -> tuple[Path, Path]:
    """Where a failed check leaves the rendered frame and the heat map: ``STEM_actual.EXT`` and
    ``STEM_err.png`` in ``directory`` (default: beside the golden)."""
    g = Path(golden)
    d = Path(directory) if directory is not None else g.parent
    return d / f"{g.stem}_actual{g.suffix}", d / f"{g.stem}_err.png"


def jsonable(x):
    """``x`` with non-finite floats as the strings ``"inf"``, ``"-inf"``, ``"nan"`` (strict JSON has none)."""
    if isinstance(x, float) and not math.isfinite(x):
        return "nan" if math.isnan(x) else ("inf" if x > 0 else "-inf")
    if isinstance(x, dict):
        return {k: jsonable(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [jsonable(v) for v in x]
    return x


def report(m: dict[str, float], checks: list[Check], **extra) -> dict:
    """The verdict as data: ``{"ok", "failed", "budgets": [Check fields], "metrics", **extra}``."""
    return jsonable(
        {
            "ok": all(c.ok for c in checks),
            "failed": [c.metric for c in checks if not c.ok],
            "budgets": [asdict(c) for c in checks],
            "metrics": m,
            **extra,
        }
    )


__all__ = [
    "Check",
    "Images",
    "artifact_paths",
    "check_budgets",
    "frame_images",
    "measure",
    "parse_budgets",
    "read_images",
    "report",
    "verdict_line",
    "write_golden",
]
