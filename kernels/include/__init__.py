"""OpenCL C headers shared by the stages (data files; a package so that setuptools ships them)."""
