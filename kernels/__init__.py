"""OpenCL C sources of clsdf: one ``.cl`` per stage and shared headers in ``include/``.

Installed as package data so a non-editable install finds them through ``importlib.resources``.
"""
