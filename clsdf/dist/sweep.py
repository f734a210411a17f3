"""Sweep points on Dask workers: ``python -m perf.tradeoff --workers N | --scheduler ADDR``.

Each point (one setting changed, a preset, a candidate) is one task. The references a point is measured
against (the exact G-buffer and the ``reference`` preset's image) are computed once, by the driver as in a
local run, and sent with every task, so the error metrics are those of a local run. Time stays a same-worker
ratio: each worker keeps its own renderer of the defaults per scene and size (built on its first point, warm
after) and follows every timed frame with one of it, so workers with different devices or loads never mix
their clocks. Results come back in the order of the local run, so fronts and tables line up.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass


@dataclass(frozen=True)
class PointSpec:
    """One point of a sweep: its label, scene, settings, and the knob and value it stands for."""

    label: str
    scene: object
    settings: object
    knob: str | None
    value: object


def _base_renderer(key: str, scene, settings, width: int, height: int):
    """The calling worker's renderer of the defaults for ``key`` (built once, then reused)."""
    from clsdf.dist.cluster import worker_state
    from clsdf.render import Renderer

    st = worker_state()
    base = st.renderers.get(key)
    if base is None:
        base = Renderer(scene, device=st.device, settings=settings, width=width, height=height)
        base.render(("color",))
        st.renderers[key] = base
    return base, st.device, st.info


def _run_point(measure: Callable, key: str, base_scene, base_settings, width, height, frames, refs, spec):
    base, dev, info = _base_renderer(key, base_scene, base_settings, width, height)
    m = measure(spec.scene, spec.settings, width, height, refs, dev, frames, base)
    m.update(label=spec.label, knob=spec.knob, value=spec.value, worker=info["worker"], device=info["device"])
    return m


def map_points(
    client,
    measure: Callable,
    key: str,
    base_scene,
    base_settings,
    width: int,
    height: int,
    frames: int,
    refs,
    specs: Sequence[PointSpec],
    progress=None,
) -> list[dict]:
    """Measure ``specs`` on ``client``'s workers with ``measure`` (perf.tradeoff.measure_paired's signature).

    Parameters
    ----------
    key : names the scene and size, for the workers' cached renderer of the defaults
    refs : the references of ``base_scene`` at this size (computed once by the caller)

    Returns
    -------
    ``measure``'s dicts with ``label``, ``knob``, ``value``, ``worker`` and ``device`` added, in ``specs``'
    order.
    """
    from distributed import as_completed

    from clsdf.dist.cluster import task_resources
    from clsdf.frames import progress_bar

    res = task_resources(client)
    [refs_f] = client.scatter([refs], broadcast=True)
    futs = [
        client.submit(
            _run_point,
            measure,
            key,
            base_scene,
            base_settings,
            width,
            height,
            frames,
            refs_f,
            s,
            resources=res,
            pure=False,
        )
        for s in specs
    ]
    index = {f.key: i for i, f in enumerate(futs)}
    out: list = [None] * len(futs)
    bar = progress_bar(len(futs), "points", "point", progress)
    try:
        for fut in as_completed(futs, loop=client.loop):
            out[index[fut.key]] = fut.result()
            bar.update(1)
    finally:
        bar.close()
    return out


def _tune_point(scene, settings, base_settings, width, height, refs, frames) -> dict:
    """Worker side: ``measure`` the candidate, then the defaults right after on this worker's device."""
    from clsdf.dist.cluster import worker_state
    from clsdf.measure import measure

    st = worker_state()
    m = measure(scene, settings, width, height, refs, st.device, frames)
    b = measure(scene, base_settings, width, height, refs, st.device, frames)
    m.update(x_default=m["ms"] / b["ms"], worker=st.info["worker"], device=st.info["device"])
    return m


def tune_mapper(client, scene, width: int | None, height: int | None, frames: int) -> Callable:
    """For :func:`clsdf.measure_cmd.tune`'s ``mapper``: measure each round's candidates on the workers."""
    from clsdf.dist.cluster import task_resources

    def make(base_settings, refs):
        res = task_resources(client)
        [refs_f] = client.scatter([refs], broadcast=True)

        def run(batch: list) -> list[dict]:
            futs = [
                client.submit(
                    _tune_point,
                    scene,
                    s,
                    base_settings,
                    width,
                    height,
                    refs_f,
                    frames,
                    resources=res,
                    pure=False,
                )
                for s in batch
            ]
            return client.gather(futs)

        return run

    return make
