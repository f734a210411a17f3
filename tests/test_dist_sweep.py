"""The trade study on Dask workers (perf.tradeoff's --workers hook): every error metric of every point
equals the local run's, the points come back in the local order, and time is a ratio to the defaults
measured on the same worker."""

from __future__ import annotations

import pytest

pytest.importorskip("distributed", reason="the dist extra (dask[distributed]) is not installed")

from distributed import WorkerPlugin  # noqa: E402

from clsdf.scene import Scene  # noqa: E402

SCENE = """
[camera]
position = [0, 1.5, 6]
target = [0, 0.5, 0]
resolution = [32, 24]

[[lights]]
position = [2, 5, 3]

[materials.m]
color = [0.8, 0.5, 0.3]

[[objects]]
name = "floor"
material = "m"
shape = { box = { size = [8, 0.2, 8] } }
position = [0, -0.1, 0]

[[objects]]
name = "ball"
material = "m"
shape = { sphere = { radius = 1.0 } }
position = [0, 1, 0]

[[objects]]
name = "ring"
material = "m"
shape = { torus = { major = 0.9, minor = 0.2 } }
position = [1.8, 0.5, 0.5]
"""
SWEEPS = {"trace.max_steps": [8, 250], "ao.taps": [2, 8]}
TIMING = {"ms", "base_ms", "x_default", "stages", "worker", "device"}


def test_sweep_on_workers_equals_local():
    tradeoff = pytest.importorskip("perf.tradeoff", reason="perf.tradeoff needs the perf extra")
    from clsdf.dist.cluster import open_client
    from hostsched.device import shared_device

    scene = Scene.loads(SCENE)
    dev = shared_device("pocl")
    only = set(SWEEPS)
    local = tradeoff.run_scene("t", scene, 32, 24, SWEEPS, 1, dev, only)
    with open_client(workers=2, device="pocl") as client:
        dist = tradeoff.run_scene("t", scene, 32, 24, SWEEPS, 1, dev, only, client=client)
    assert [p["label"] for p in dist["points"]] == [p["label"] for p in local["points"]]
    assert len(local["points"]) == 4
    for a, b in zip(local["points"], dist["points"], strict=True):
        assert {k: v for k, v in a.items() if k not in TIMING} == {
            k: v for k, v in b.items() if k not in TIMING
        }, a["label"]
        assert b["x_default"] > 0 and "Portable Computing Language" in b["device"]
    # Two points with 8 steps versus 250 differ in depth error: the study measured something.
    steps = {p["value"]: p for p in dist["points"] if p["knob"] == "trace.max_steps"}
    assert steps[8]["depth_px_p99"] > steps[250]["depth_px_p99"]


def test_tune_on_workers_measures_as_locally():
    """clsdf tune's rounds on two workers: the same candidates in the same order, each with the local run's
    error metrics; times are same-worker ratios put on the scale of the defaults timed here."""
    from clsdf.dist.cluster import open_client
    from clsdf.dist.sweep import tune_mapper
    from clsdf.measure_cmd import tune

    scene = Scene.loads(SCENE)
    budget = {"depth_px_p99": 1e6}
    _, _, local = tune(scene, budget, 32, 24, "pocl", evals=5, frames=1, log=lambda s: None)
    with open_client(workers=2, device="pocl") as client:
        mapper = tune_mapper(client, scene, 32, 24, 1)
        _, _, dist = tune(scene, budget, 32, 24, "pocl", evals=5, frames=1, log=lambda s: None, mapper=mapper)
    assert [h["settings"] for h in dist] == [h["settings"] for h in local] and len(local) == 5
    skip = TIMING | {"settings"}
    for a, b in zip(local, dist, strict=True):
        assert {k: v for k, v in a.items() if k not in skip} == {k: v for k, v in b.items() if k not in skip}
    assert all(b["ms"] == b["x_default"] * dist[0]["ms"] for b in dist[1:])
    assert all("Portable Computing Language" in b["device"] for b in dist[1:])


class KillOnSecondPoint(WorkerPlugin):
    """Test-only worker plugin: SIGKILLs worker ``victim`` 50 ms into the second point it starts, once."""

    name = "test-kill-mid-point"

    def __init__(self, marker: str, victim):
        self.marker, self.victim = marker, victim

    def setup(self, worker):
        self.worker, self.started = worker, 0

    def transition(self, key, start, finish, **kwargs):
        import os
        import threading

        if finish != "executing" or not str(key).startswith("_run_point"):
            return
        if self.worker.name != self.victim or os.path.exists(self.marker):
            return
        self.started += 1
        if self.started == 2:
            threading.Thread(target=self._kill, daemon=True).start()

    def _kill(self):
        import os
        import signal
        import time
        from pathlib import Path

        time.sleep(0.05)
        Path(self.marker).write_text("killed")
        os.kill(os.getpid(), signal.SIGKILL)


def test_sweep_survives_a_killed_worker(tmp_path):
    """A worker SIGKILLed in the middle of a point: the point re-runs on a worker and every metric is still
    the local run's."""
    tradeoff = pytest.importorskip("perf.tradeoff", reason="perf.tradeoff needs the perf extra")
    from clsdf.dist.cluster import open_client
    from hostsched.device import shared_device

    scene = Scene.loads(SCENE)
    dev = shared_device("pocl")
    sweeps = {"trace.max_steps": [8, 32, 250], "ao.taps": [2, 8]}
    local = tradeoff.run_scene("t", scene, 32, 24, sweeps, 1, dev, set(sweeps))
    marker = tmp_path / "killed"
    with open_client(workers=2, device="pocl") as client:
        victim = sorted(w["name"] for w in client.scheduler_info()["workers"].values())[0]
        client.register_plugin(KillOnSecondPoint(str(marker), victim))
        dist = tradeoff.run_scene("t", scene, 32, 24, sweeps, 1, dev, set(sweeps), client=client)
    assert marker.exists()
    for a, b in zip(local["points"], dist["points"], strict=True):
        assert {k: v for k, v in a.items() if k not in TIMING} == {
            k: v for k, v in b.items() if k not in TIMING
        }, a["label"]
