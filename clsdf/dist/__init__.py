"""Sequences and bakes on Dask distributed, one OpenCL device per worker.

- :mod:`clsdf.dist.cluster`: a local cluster (``--workers N``) or an existing scheduler (``--scheduler ADDR``),
  and the worker plugin that gives each worker its device and keeps programs and fields warm;
- :mod:`clsdf.dist.chunks`: how a frame range is cut into chunks, and the warm-up frames each chunk renders
  and does not write;
- :mod:`clsdf.dist.sequence`: ``clsdf render --frames A:B --workers N``;
- :mod:`clsdf.dist.bake`: ``clsdf bake`` of many meshes into the shared field cache.

Workers need the scene, its meshes and the output directory at the same paths as the driver (one machine, or
a shared filesystem as on HPC clusters); frames are written by the workers, atomically, under their final
names.
"""
