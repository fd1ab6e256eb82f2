"""Taichi ndarrays of a body: made from numpy, in the float type ``ti.init`` chose.

Every per-body array of the run time is an ndarray, so kernels compiled for one body serve
every other (sim.launch). Element types are vectors and matrices of the scalar kind.
"""
import gc
import weakref

import numpy as np
import taichi as ti
from taichi.lang import impl

_made = weakref.WeakSet()   # the ndarrays made here that are still alive


def forget_arrays():
    """Detaches from Taichi every ndarray made here, before ``ti.init`` replaces the program.

    Taichi 1.7 frees a garbage-collected ndarray through whichever program is current, by the
    address of its C++ object: one that outlived the program it was made in (a test's module
    fixture, a cycle the collector had not reached) would later free a live array of the next
    program that got the same address, which then reads garbage or crashes. Garbage goes now,
    through its own program; what is still referenced loses its C++ object (using it raises)."""
    gc.collect()
    for array in list(_made):
        array.arr = None   # Ndarray.__del__ then hands Taichi a null pointer, which it ignores
    _made.clear()


def _keep(array):
    _made.add(array)
    return array


def real_type():
    """The Taichi float type of the running program (f32 or f64)."""
    return impl.get_runtime().default_fp


def real_dtype():
    """The numpy dtype of the arrays' floats under the current ti.init."""
    return np.float64 if real_type() == ti.f64 else np.float32


def element_type(scalar, element=()):
    """The scalar type, or a vector (element (n,)) or matrix (element (n, m)) of it."""
    if len(element) == 0:
        return scalar
    if len(element) == 1:
        return ti.types.vector(element[0], scalar)
    return ti.types.matrix(element[0], element[1], scalar)


def zeros(shape, kind="real", element=()):
    """A zero-filled ndarray of ``shape`` elements; kind "real" (the float type) or "int" (i32)."""
    shape = (shape,) if np.isscalar(shape) else tuple(int(n) for n in shape)
    array = _keep(ti.ndarray(element_type(real_type() if kind == "real" else ti.i32, tuple(element)), shape))
    # from numpy, not fill: Taichi's fill of a matrix element warns about large matrices
    array.from_numpy(np.zeros(shape + tuple(element), real_dtype() if kind == "real" else np.int32))
    return array


def upload(values, kind="real", element_dims=0):
    """An ndarray holding ``values`` (numpy-like): the last ``element_dims`` axes make up the
    element (a vector or a matrix), the others the array's shape. An empty array gets one
    zero row (Taichi has no empty ndarrays; the kernels are told how many rows count)."""
    values = np.asarray(values)
    dtype = real_dtype() if kind == "real" else np.int32
    values = np.ascontiguousarray(values, dtype=dtype)
    split = values.ndim - element_dims
    shape = values.shape[:split]
    if 0 in shape:
        return zeros(tuple(max(n, 1) for n in shape), kind, values.shape[split:])
    array = _keep(ti.ndarray(element_type(real_type() if kind == "real" else ti.i32, values.shape[split:]), shape))
    array.from_numpy(values)
    return array


def as_real(values):
    """``values`` as a contiguous array of the arrays' float type, ready for from_numpy."""
    return np.ascontiguousarray(values, dtype=real_dtype())


def fill(array, value):
    """Every element of ``array`` set to ``value``, through numpy: Taichi's own fill of a vector
    or matrix ndarray compiles a kernel instance for every value object it is given."""
    element = tuple(getattr(array, "element_shape", ()) or ())
    kind = real_dtype() if array.dtype in (ti.f32, ti.f64) else np.int32
    array.from_numpy(np.full(tuple(array.shape) + element, value, dtype=kind))
