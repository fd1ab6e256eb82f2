"""The run time: the body, its active set, the step pipeline, level switching and output."""
from sim.backend import lighten_kernel_debug_info

lighten_kernel_debug_info()   # every process that builds kernels imports sim first
