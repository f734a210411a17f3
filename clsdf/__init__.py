"""clsdf: a deferred signed-distance-field renderer on OpenCL."""
