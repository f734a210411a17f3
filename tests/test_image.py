"""Images: round trips through OpenImageIO per format, sRGB encoding, AOV channels, atomic writes, errors."""

from __future__ import annotations

import os
import stat

import numpy as np
import OpenImageIO as oiio
import pytest

from clsdf.errors import UserError
from clsdf.image import FORMATS, LDR, check_output_path, linear_to_srgb8, read_image, write_image


def _srgb_ref(c: np.ndarray) -> np.ndarray:
    """IEC 61966-2-1 in float64, written from the standard, rounded to 8 bits."""
    c = np.clip(c.astype(np.float64), 0.0, 1.0)
    s = np.where(c <= 0.0031308, 12.92 * c, 1.055 * c ** (1 / 2.4) - 0.055)
    return np.floor(s * 255.0 + 0.5)


def _color(h: int = 9, w: int = 13, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    c = rng.uniform(0.0, 1.0, (h, w, 4)).astype(np.float32)
    c[..., 3] = 1.0
    return c


def test_srgb_encode_matches_formula():
    x = np.linspace(0.0, 1.0, 100001, dtype=np.float32)
    got = linear_to_srgb8(x).astype(np.int64)
    ref = _srgb_ref(x)
    # float32 against float64 may round differently only exactly at a half step.
    assert np.abs(got - ref).max() <= 1
    assert np.mean(got != ref) < 1e-3
    # Fixed points and what happens outside [0, 1].
    assert linear_to_srgb8(np.array([0.0, 1.0, 0.5, 0.0031308], np.float32)).tolist() == [0, 255, 188, 10]
    special = np.array([-1.0, 2.0, np.nan, np.inf, -np.inf], np.float32)
    assert linear_to_srgb8(special).tolist() == [0, 255, 0, 255, 0]
    # Monotone, and the full range is reached.
    assert np.all(np.diff(got) >= 0) and got.min() == 0 and got.max() == 255


@pytest.mark.parametrize("ext", [".png", ".tif", ".tiff"])
def test_lossless_8bit_round_trip(tmp_path, ext):
    c = _color()
    p = write_image(tmp_path / f"a{ext}", c)
    data, names = read_image(p)
    assert data.shape == (9, 13, 3) and names == ["R", "G", "B"]
    assert np.array_equal(np.round(data * 255.0), _srgb_ref(c[..., :3]))
    assert [x.name for x in tmp_path.iterdir()] == [f"a{ext}"]  # no temp file left over


@pytest.mark.parametrize("ext", [".jpg", ".jpeg"])
def test_jpeg_round_trip(tmp_path, ext):
    # JPEG is lossy: a smooth image comes back close, not equal.
    y, x = np.mgrid[0:32, 0:48] / np.array([32.0, 48.0])[:, None, None]
    c = np.stack([x, y, 0.5 * (x + y), np.ones_like(x)], -1).astype(np.float32) ** 2.2
    data, names = read_image(write_image(tmp_path / f"a{ext}", c))
    assert data.shape == (32, 48, 3) and names == ["R", "G", "B"]
    err = np.abs(data * 255.0 - _srgb_ref(c[..., :3]))
    assert err.mean() < 2.0 and err.max() < 16


def test_file_mode_follows_umask(tmp_path):
    old = os.umask(0o022)
    try:
        p = write_image(tmp_path / "a.png", _color())
    finally:
        os.umask(old)
    assert stat.S_IMODE(p.stat().st_mode) == 0o644


def test_exr_float_exact_with_aovs(tmp_path):
    rng = np.random.default_rng(1)
    h, w = 7, 11
    color = rng.normal(0.0, 10.0, (h, w, 4)).astype(np.float32)  # HDR, negative, > 1: kept as is
    depth = rng.uniform(0.1, 1e4, (h, w)).astype(np.float32)
    depth[0, 0] = -1.0
    n = rng.normal(size=(h, w, 3))
    normal = (n / np.linalg.norm(n, axis=-1, keepdims=True)).astype(np.float32)
    ids = rng.integers(0, 256, (h, w)).astype(np.uint8)
    steps = rng.integers(0, 2000, (h, w)).astype(np.uint16)
    aovs = {"depth": depth, "normal": normal, "id": ids, "steps": steps}
    data, names = read_image(write_image(tmp_path / "a.exr", color, aovs))
    want = ["R", "G", "B", "A", "depth", "normal.X", "normal.Y", "normal.Z", "id", "steps"]
    # OpenEXR keeps channels sorted by name; OpenImageIO puts R, G, B, A first on reading.
    assert names[:4] == want[:4] and sorted(names) == sorted(want) and data.shape == (h, w, len(want))
    ch = {n: data[..., i] for i, n in enumerate(names)}
    assert np.array_equal(np.stack([ch[c] for c in "RGBA"], -1), color)
    assert np.array_equal(ch["depth"], depth)
    assert np.array_equal(np.stack([ch[f"normal.{c}"] for c in "XYZ"], -1), normal)
    assert np.array_equal(ch["id"], ids.astype(np.float32))
    assert np.array_equal(ch["steps"], steps.astype(np.float32))


def test_exr_rgb_only(tmp_path):
    c = _color()[..., :3]
    data, names = read_image(write_image(tmp_path / "a.exr", c))
    assert names == ["R", "G", "B"] and np.array_equal(data, c)


def test_ldr_ignores_aovs_and_alpha(tmp_path):
    c = _color()
    c[..., 3] = 0.25
    data, names = read_image(write_image(tmp_path / "a.png", c, {"depth": np.ones(c.shape[:2], np.float32)}))
    assert names == ["R", "G", "B"]
    assert np.array_equal(np.round(data * 255.0), _srgb_ref(c[..., :3]))  # colour unpremultiplied, as given


@pytest.mark.parametrize("ext", sorted(FORMATS))
def test_case_insensitive_extension(tmp_path, ext):
    p = write_image(tmp_path / f"a{ext.upper()}", _color())
    assert p.is_file() and read_image(p)[0].shape[:2] == (9, 13)


class _FailingOutput:
    """Opens the real temporary file, writes part of it, then fails as a full disk would."""

    seen: list[list[str]] = []

    def __init__(self, path: str, mode: str):
        self.path, self.mode = path, mode

    def open(self, path, spec):
        with open(path, "wb") as f:
            f.write(b"\x89PNG partial")
        return True

    def write_image(self, pixels):
        _FailingOutput.seen.append(sorted(os.listdir(os.path.dirname(self.path))))
        if self.mode == "raise":
            raise OSError(28, "No space left on device")
        return False

    def geterror(self):
        return "simulated failure"

    def close(self):
        return True


@pytest.mark.parametrize("mode", ["raise", "false"])
@pytest.mark.parametrize("existing", [False, True])
def test_atomic_write_leaves_nothing_on_failure(tmp_path, monkeypatch, mode, existing):
    target = tmp_path / "out.png"
    if existing:
        target.write_bytes(b"old contents")
    _FailingOutput.seen = []
    monkeypatch.setattr(oiio.ImageOutput, "create", staticmethod(lambda path: _FailingOutput(path, mode)))
    exc = OSError if mode == "raise" else UserError
    with pytest.raises(exc) as info:
        write_image(target, _color())
    if mode == "false":
        assert "out.png: write failed: simulated failure" in str(info.value)
    # The partial file existed under a temporary name while writing...
    (during,) = _FailingOutput.seen
    tmp = [n for n in during if n != "out.png"]
    assert len(tmp) == 1 and tmp[0].startswith(".out.") and tmp[0].endswith(".tmp.png")
    # ... and afterwards nothing but what was there before.
    assert sorted(os.listdir(tmp_path)) == (["out.png"] if existing else [])
    if existing:
        assert target.read_bytes() == b"old contents"


def test_atomic_write_no_writer(tmp_path, monkeypatch):
    monkeypatch.setattr(oiio.ImageOutput, "create", staticmethod(lambda path: None))
    with pytest.raises(UserError, match="OpenImageIO cannot write"):
        write_image(tmp_path / "a.exr", _color())
    assert os.listdir(tmp_path) == []


@pytest.mark.parametrize("name", ["a.bmp", "a", "a.png.gz", "a.webp"])
def test_bad_extension(tmp_path, name):
    with pytest.raises(UserError) as exc:
        write_image(tmp_path / name, _color())
    msg = str(exc.value)
    assert name in msg and "unknown image extension" in msg
    assert ".exr, .jpeg, .jpg, .png, .tif, .tiff" in msg
    assert os.listdir(tmp_path) == []


def test_missing_directory(tmp_path):
    with pytest.raises(UserError, match="directory .*nope' does not exist"):
        write_image(tmp_path / "nope" / "a.png", _color())
    assert os.listdir(tmp_path) == []


def test_target_is_a_directory(tmp_path):
    (tmp_path / "d.png").mkdir()
    with pytest.raises(UserError, match="is a directory"):
        check_output_path(tmp_path / "d.png")


def test_unwritable_directory(tmp_path):
    d = tmp_path / "ro"
    d.mkdir()
    d.chmod(0o555)
    try:
        target = d if not os.access(d, os.W_OK) else None
        if target is None and not os.access("/proc/self", os.W_OK):
            target = "/proc/self"  # running as root, a mode does not stop us; /proc/self does
        if target is None:
            pytest.skip("no unwritable directory available")
        with pytest.raises(UserError, match="is not writable"):
            write_image(os.path.join(target, "a.png"), _color())
        assert not os.path.exists(os.path.join(target, "a.png"))
    finally:
        d.chmod(0o755)


def test_read_errors(tmp_path):
    with pytest.raises(UserError, match="no such image file"):
        read_image(tmp_path / "missing.png")
    (tmp_path / "junk.png").write_bytes(b"not a png")
    with pytest.raises(UserError, match="junk.png: cannot read"):
        read_image(tmp_path / "junk.png")


def test_ldr_set_is_8bit_and_exr_is_float():
    assert ".exr" not in LDR and FORMATS == LDR | {".exr"}
