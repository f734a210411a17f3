"""Host scheduler of clsdf: devices, programs, feature sets, buffers, the frame graph and profiling.

It never imports :mod:`clsdf`; it takes plain arrays and its own small dataclasses.
"""
