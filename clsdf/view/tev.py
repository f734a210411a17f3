"""Streaming frames to the tev image viewer (``clsdf render --display-server HOST:PORT``), as pbrt-v4 does.

tev (github.com/Tom94/tev) listens for images on TCP port 14158 (``tev --host HOST:PORT``; over SSH,
``ssh -R 14158:localhost:14158 render-host`` shows a remote render on the local screen). Each frame becomes one
image named after the scene, created once with channels R, G, B, A and the AOVs asked for (the EXR names:
``depth``, ``normal.X/Y/Z``, ``id``, ...), then updated in place: a sequence replaces the pixels of that one
image frame after frame. Values are linear float32 (tev applies its own display transform). The client is
PyPI's ``tevclient`` (the view extra).
"""

from __future__ import annotations

import numpy as np

from clsdf.errors import UserError


def parse_address(text: str) -> tuple[str, int]:
    """``HOST:PORT`` (``[v6]:PORT`` for IPv6; ``PORT`` alone means localhost) -> (host, port)."""
    host, sep, port = text.rpartition(":")
    if not sep:
        host, port = "localhost", text
    host = host.strip("[]") or "localhost"
    if not port.isdigit() or not 0 < int(port) < 65536:
        raise UserError(
            f"--display-server {text}: expected HOST:PORT, e.g. localhost:14158 (tev's default port)"
        )
    return host, int(port)


def channels(color: np.ndarray, aovs: dict[str, np.ndarray]) -> tuple[list[str], np.ndarray]:
    """The channel names and the (H, W, C) float32 stack of a frame's colour and AOVs."""
    names, planes = ["R", "G", "B", "A"], [color[..., i] for i in range(4)]
    for name, a in aovs.items():
        a = np.asarray(a, np.float32)
        if a.ndim == 2:
            names.append(name)
            planes.append(a)
        else:
            suffixes = (
                "XYZ" if a.shape[2] == 3 else "UV"[: a.shape[2]] if a.shape[2] <= 2 else range(a.shape[2])
            )
            for i, s in enumerate(suffixes):
                names.append(f"{name}.{s}")
                planes.append(a[..., i])
    return names, np.stack(planes, -1).astype(np.float32)


class TevStream:
    """A connection to tev that shows frames in one image, updated in place.

    Raises UserError (one line, naming the address) when tev does not answer.
    """

    def __init__(self, address: str, image_name: str):
        try:
            import tevclient
        except ImportError as exc:
            raise UserError("--display-server needs tevclient: pip install 'clsdf[view]'") from exc
        self.address = address
        self.name = image_name
        host, port = parse_address(address)
        self._ipc = tevclient.TevIpc(host, port)
        try:
            self._ipc.__enter__()
        except OSError as exc:
            raise UserError(
                f"--display-server {address}: cannot connect ({exc.strerror or exc}); is tev running there "
                f"(tev --host {host}:{port})?"
            ) from None
        self._shape: tuple | None = None

    def send(self, color: np.ndarray, aovs: dict[str, np.ndarray] | None = None) -> None:
        """Show one frame: ``color`` (H, W, 4) linear float32 and the AOVs as in :class:`clsdf.render.Frame`."""
        names, img = channels(color, aovs or {})
        try:
            if self._shape != (img.shape, tuple(names)):  # first frame, or a new size: (re)create the image
                self._ipc.create_image(self.name, img.shape[1], img.shape[0], names, grab_focus=True)
                self._shape = (img.shape, tuple(names))
            self._ipc.update_image(self.name, img, names)
        except OSError as exc:
            raise UserError(f"--display-server {self.address}: tev closed the connection ({exc})") from None

    def close(self) -> None:
        self._ipc.__exit__(None, None, None)
