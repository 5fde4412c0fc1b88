"""Transfer backends: one interface, an OpenCL (PoCL) and an Embree implementation."""
