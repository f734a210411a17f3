"""One module per frame stage; each owns the kernel of the same name in ``kernels/``."""
