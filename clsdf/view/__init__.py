"""``clsdf view``: an interactive viewer in the browser.

A local aiohttp server (:mod:`clsdf.view.server`, whose docstring gives the measurement that chose aiohttp over
Starlette on uvicorn) renders the scene with one :class:`clsdf.render.Renderer` per open page
(:mod:`clsdf.view.session`) and streams JPEG frames over a WebSocket; the page (``static/``: plain
HTML and JavaScript, no build step, no CDN) sends camera moves, AOV and setting changes and pixel picks as JSON
messages, each checked by :mod:`clsdf.view.protocol` before it touches the renderer.
"""
