"""Kernels bound to one body's arrays: ``Launch(kernel, arrays)(dt, count)``.

Every kernel of the run time is a module-level ``@ti.kernel`` whose parameters are named after
the arrays it reads and writes (``x``, ``tet_nodes``, ``vertex_mass``, ...), so one compiled
kernel serves every body. A Launch binds a kernel to a body once: ndarray and template
parameters are looked up by name in the body's arrays, and a call passes the others (scalars)
in order.

Why not call the kernel directly: Taichi 1.7 checks and converts every argument in Python at
every call, several microseconds per ndarray; a step that passes 50 arrays would spend more
time there than a few hundred elements take to step. After its first call (which goes through
Taichi, compiling or loading the kernel), a Launch sets the arguments on a launch context
itself and launches the compiled kernel (bench/compile_times.py: launch overhead). (A launch
context cannot be reused: launching turns its array handles into raw pointers.) Set $ADAPTIVE_FEM_PLAIN_LAUNCH=1 to call through Taichi every time (tests/test_launch.py
checks both give the same bits).
"""
import os

from taichi.lang import impl
from taichi.lang.kernel_impl import template
from taichi.types import ndarray_type, primitive_types

PLAIN_ENV = "ADAPTIVE_FEM_PLAIN_LAUNCH"


class LaunchError(TypeError):
    """A kernel parameter that the body's arrays do not provide."""


class Launch:
    """``kernel`` with the parameters found in ``arrays`` (a mapping name -> ndarray or template
    value) bound; the remaining parameters, scalars, are the call's arguments, in order."""

    def __init__(self, kernel, arrays):
        self.kernel = kernel
        primal = kernel._primal
        self.name = primal.func.__name__
        self._slots = []          # per parameter: ("bound", value) or ("free", position)
        self.free_names = []
        self._return_types = primal.return_type
        self._fast = None         # set after the first call: (kernel, compiled, ndarray setters, scalar setters)
        self._plain = bool(os.environ.get(PLAIN_ENV))
        for argument in primal.arguments:
            annotation, name = argument.annotation, argument.name
            if name in arrays:
                self._slots.append(("bound", arrays[name]))
            elif isinstance(annotation, (template, ndarray_type.NdarrayType)):
                raise LaunchError(f"kernel {self.name}: no array or template value named {name!r} to bind")
            else:
                self._slots.append(("free", len(self.free_names)))
                self.free_names.append(name)

    def _arguments(self, values):
        if len(values) != len(self.free_names):
            raise TypeError(f"kernel {self.name} takes {', '.join(self.free_names) or 'no arguments'}; "
                            f"got {len(values)} value(s)")
        return [value if kind == "bound" else values[value] for kind, value in self._slots]

    def __call__(self, *values):
        if self._fast is not None:
            return self._launch(values)
        args = self._arguments(values)
        result = self.kernel(*args)
        if not self._plain:
            self._fast = self._prepare(args)
        return result

    def _prepare(self, args):
        """The launch recipe of the compiled kernel for these arguments' types (the kernel has
        just been called with them, so it is compiled): the index of each bound array, and the
        setter, index and value source of each scalar (template parameters are compiled in and
        have none). None when a parameter is of a kind this launcher does not set (Taichi then
        does, every call)."""
        primal = self.kernel._primal
        key = primal.ensure_compiled(*args)
        kernel_cpp = primal.compiled_kernels[key]
        program = impl.get_runtime().prog
        compiled = program.compile_kernel(program.config(), program.get_device_caps(), kernel_cpp)
        ndarrays, scalars, index = [], [], 0
        for argument, (kind, value) in zip(primal.arguments, self._slots):
            annotation = argument.annotation
            if isinstance(annotation, template):
                continue
            if isinstance(annotation, ndarray_type.NdarrayType):
                if not hasattr(value, "arr"):   # a numpy array: Taichi copies it in and out
                    return None
                ndarrays.append(((index,), value.arr))
            elif id(annotation) in primitive_types.real_type_ids:
                scalars.append(((index,), "set_arg_float", float, kind, value))
            elif id(annotation) in primitive_types.integer_type_ids:
                scalars.append(((index,), "set_arg_int", int, kind, value))
            else:
                return None
            index += 1
        return kernel_cpp, compiled, ndarrays, scalars

    def _launch(self, values):
        kernel_cpp, compiled, ndarrays, scalars = self._fast
        if len(values) != len(self.free_names):
            raise TypeError(f"kernel {self.name} takes {', '.join(self.free_names)}; got {len(values)} value(s)")
        context = kernel_cpp.make_launch_context()
        for index, array in ndarrays:
            context.set_arg_ndarray(index, array)
        for index, setter, cast, kind, value in scalars:
            getattr(context, setter)(index, cast(values[value] if kind == "free" else value))
        program = impl.get_runtime().prog
        program.launch_kernel(compiled, context)
        if self._return_types is None:
            return None
        program.synchronize()
        primal = self.kernel._primal
        results = [primal.construct_kernel_ret(context, kind, (i,)) for i, kind in enumerate(self._return_types)]
        return results[0] if len(results) == 1 else results
