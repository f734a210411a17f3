"""The float64 twins of ``kernels/include/sdf.h`` moved into the package (:mod:`clsdf.sdf_ref`), where the
reference tracer uses them; this module re-exports them so that tests keep importing ``tests.sdf_ref``."""

from clsdf.sdf_ref import *  # noqa: F403
from clsdf.sdf_ref import __all__  # noqa: F401
