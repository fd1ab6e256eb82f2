"""Starting Taichi, and the compile settings every kernel of the project is built with.

``init_taichi`` is the one ``ti.init`` of the command line, the tests, the benchmark and the
tools. Kernels compile once per configuration (element order, precision, backend, thread
count) whatever the mesh (docs/performance.md, "Compiling"):

- Per-body data are ndarray arguments, so a kernel's compiled code does not depend on a
  mesh's sizes (sim.launch binds them).
- ``cfg_optimization=False, opt_level=0``: Taichi's control-flow-graph passes (store-to-load
  forwarding, dead-store elimination) and its whole-kernel common subexpression elimination
  grow faster than linearly with a kernel's length and were most of its compile time; LLVM
  and the SPIR-V optimizer do the same work after them, so steps run as fast without them
  (bench/step_ab.py compares step times with another commit).
- ``shared_func``: the per-element physics is compiled once per program as a Taichi real
  function on the LLVM backends (cpu, cuda), where every kernel that calls it shares it,
  instead of once inside each kernel; on the other backends it is inlined. A kernel (or a
  real function) calls at most one of them directly; ``inline_func`` is for the rest.
"""
import os
import sys
import types
import weakref

import taichi as ti
from taichi.lang import impl

from sim.arrays import forget_arrays

# Bytes of compiled kernels Taichi's offline cache keeps before it drops the least recently
# used quarter (its default, 100 MB, is less than the tests and the benchmark use together).
OFFLINE_CACHE_BYTES = int(os.environ.get("TI_OFFLINE_CACHE_MAX_SIZE_OF_FILES", 2 ** 30))   # an int32 in Taichi

# $ADAPTIVE_FEM_INLINE=1 inlines the shared functions on every backend (the compile-time comparison).
INLINE_ENV = "ADAPTIVE_FEM_INLINE"
# Backends whose code generator is LLVM's: they have real functions.
REAL_FUNCTION_ARCHES = ("x64", "arm64", "cuda")


def current_arch_name():
    """The backend of the running Taichi program: "x64", "arm64", "cuda", "vulkan", "metal", ..."""
    return str(impl.current_cfg().arch).split(".")[-1]


def real_functions_supported():
    return current_arch_name() in REAL_FUNCTION_ARCHES


# The vector and matrix types shared functions may name in their annotations, as strings:
# ti.types made at import would fix the float type before ti.init chose it.
SHARED_TYPES = {"vec3": (3,), "vec6": (6,), "mat3": (3, 3), "mat6": (6, 6), "mat6x4": (6, 4), "mat6x10": (6, 10)}


def _typed(body, float_type):
    """A copy of ``body`` whose string annotations (SHARED_TYPES) are types of ``float_type``."""
    def resolve(annotation):
        if isinstance(annotation, tuple):
            return tuple(resolve(a) for a in annotation)
        if isinstance(annotation, str):
            shape = SHARED_TYPES[annotation]
            return ti.types.vector(shape[0], float_type) if len(shape) == 1 else ti.types.matrix(*shape, float_type)
        return annotation
    copy = types.FunctionType(body.__code__, body.__globals__, body.__name__, body.__defaults__, body.__closure__)
    copy.__annotations__ = {name: resolve(a) for name, a in body.__annotations__.items()}
    copy.__doc__ = body.__doc__
    return copy


def _untyped(body):
    """A copy of ``body`` for ti.func: arrays as templates, values unannotated, no return type."""
    copy = types.FunctionType(body.__code__, body.__globals__, body.__name__, body.__defaults__, body.__closure__)
    copy.__annotations__ = {name: ti.template() for name, a in body.__annotations__.items()
                            if isinstance(a, ti.types.ndarray_type.NdarrayType)}
    return copy


class shared_func:
    """A Taichi function compiled once per program and shared by every kernel that calls it.

    On the LLVM backends it is a ``ti.real_func``: Taichi compiles its body once and the
    kernels call it; elsewhere a plain ``ti.func``, inlined. ``body`` annotates every parameter
    (``ti.i32``, ``float``, ``ti.types.ndarray()``, or a SHARED_TYPES name such as "mat3")
    and its return type.

    Taichi 1.7 has three faults this works around:
    - a real function lives in the program that compiled it, and ``ti.init`` does not forget
      it (the next program would call freed code), so one is made per program;
    - inside a real function, the control flow (if, runtime for, while) of a ``ti.func`` it
      inlines is compiled wrongly (taichi-dev/taichi#8514), so the ``ti.func``s a shared
      function calls must be straight-line code; its own body may branch and loop.
      tests/test_fem.py checks shared functions against their inlined twins;
    - a kernel's offline-cache key appends the real functions it calls in the order of their
      addresses in memory (a ``std::map<Function *, ...>`` in gen_offline_cache_key.cpp), which
      changes from process to process: a kernel that called two of them directly missed the
      cache in about half the launches and compiled again (5-6 s for the serial step). So a
      kernel or a shared function calls at most one shared function directly (the chain
      forces -> stable_pk1 -> jacobi_svd is fine); what else it needs is an ``inline_func``.
      ``direct_real_calls`` records the calls, for tests/test_compile_once.py to check.
    """

    _is_taichi_function = True   # Taichi's AST transformer calls it as one of its own functions

    def __init__(self, body):
        self.body = body
        self.__name__ = body.__name__
        self.__doc__ = body.__doc__
        self._made, self._program = {}, None

    def variant(self, real):
        """The ``ti.real_func`` (real) or the inlined ``ti.func`` of the running program."""
        program = impl.get_runtime()   # a new object at every ti.init
        if self._program is None or self._program() is not program:
            self._made, self._program = {}, weakref.ref(program)
        if real not in self._made:
            self._made[real] = (ti.real_func(_typed(self.body, program.default_fp)) if real
                                else ti.func(_untyped(self.body)))
        return self._made[real]

    def is_real(self):
        return real_functions_supported() and not os.environ.get(INLINE_ENV)

    def resolve(self):
        """What a kernel calls in the running program: the real function where the backend has them."""
        return self.variant(self.is_real())

    @property
    def func(self):   # what Taichi's AST transformer reads after a call (has_print)
        return self.resolve().func

    def __call__(self, *args):
        if self.is_real():
            _record_direct_call(self.__name__)
        return self.resolve()(*args)


_direct_calls = {"program": None, "calls": {}}


def _record_direct_call(name):
    """Notes that the callable Taichi is building (a kernel or a real function) calls ``name``."""
    runtime = impl.get_runtime()
    if _direct_calls["program"] is None or _direct_calls["program"]() is not runtime:
        _direct_calls.update(program=weakref.ref(runtime), calls={})
    caller = runtime.compiling_callable
    kernel = runtime.current_kernel
    label = f"{kernel.func.__name__ if kernel is not None else '?'}: {type(caller).__name__} {id(caller):x}"
    _direct_calls["calls"].setdefault(label, set()).add(name)


def direct_real_calls():
    """{caller: the shared functions it calls as real functions} for the running program: a
    caller is a kernel or a real function Taichi built, labelled with the kernel it was built for."""
    runtime = impl.get_runtime()
    if _direct_calls["program"] is None or _direct_calls["program"]() is not runtime:
        return {}
    return {label: sorted(names) for label, names in _direct_calls["calls"].items()}


def inline_func(body):
    """``body`` (annotated as for ``shared_func``) as a plain ``ti.func``, inlined into every
    kernel that calls it: for what a kernel needs beside the one shared function it may call."""
    return ti.func(_untyped(body))


def lighten_kernel_debug_info():
    """Makes the source position Taichi records for each statement of a kernel it builds cheap.

    Taichi 1.7 formats, for every statement of every kernel it materializes, an excerpt of the
    source with a caret line under the statement, through textwrap, to have it ready for an
    error message; it does so even when the kernel then loads from the offline cache. The
    position keeps the file, the line, the function and the source line, without the caret.
    It is not part of the kernels' cache keys. Returns whether Taichi had the hook."""
    try:
        from taichi.lang.ast.ast_transformer_utils import ASTTransformerContext
    except ImportError:
        return False
    if not hasattr(ASTTransformerContext, "get_pos_info"):
        return False

    def position(context, node):
        line = node.lineno + context.lineno_offset
        return (f'File "{context.file}", line {line}, in {context.func.func.__name__}:\n'
                f"{context.src[node.lineno - 1]}\n")
    ASTTransformerContext.get_pos_info = position
    return True


# The program init_taichi started last, and with what: a call asking for the same keeps it.
_started = dict(key=None, runtime=None, info=None)


def end_taichi():
    """Ends the running Taichi program, its arrays detached first (sim.arrays.forget_arrays):
    the next init_taichi starts a new one."""
    forget_arrays()
    ti.reset()
    _started.update(key=None, runtime=None, info=None)


def init_taichi(arch="cpu", precision="f32", deterministic=False, cache_dir=None, offline_cache=True, fresh=False):
    """ti.init on the requested backend; the CPU, with a note on stderr, when it is not available.

    arch: "cpu", "cuda", "vulkan" or "metal"; precision: "f32" or "f64", the float type of
    the arrays; deterministic: one CPU thread, so that runs repeat bitwise whatever the
    thread count; cache_dir: Taichi's offline kernel cache (default: Taichi's, or
    $TI_OFFLINE_CACHE_FILE_PATH); offline_cache: False compiles every kernel afresh (tests that
    must not read the cache). Returns a dict: requested (arch), backend (what runs),
    precision, note (the text printed, or None), taichi (version "1.7.4").

    A second call with the same arguments keeps the running program, and with it every kernel
    already built: ti.init would drop them, and building a kernel's IR again costs about as much
    as loading it from the offline cache (several runs in one process: tests, the fuzzer, the
    bench). ``fresh`` starts a new program anyway (tests of what a new program does).
    """
    key = (arch, precision, bool(deterministic), None if cache_dir is None else str(cache_dir), bool(offline_cache))
    runtime = impl.get_runtime()
    if (not fresh and _started["key"] == key and _started["runtime"] is runtime
            and runtime.prog is not None):
        if _started["info"]["note"]:
            print(f"note: {_started['info']['note']}", file=sys.stderr)
        return dict(_started["info"])
    fp = ti.f64 if precision == "f64" else ti.f32
    backends = dict(cpu=ti.cpu, cuda=ti.cuda, vulkan=ti.vulkan, metal=ti.metal)
    options = dict(default_fp=fp, offline_cache=offline_cache, cfg_optimization=False, opt_level=0)
    if not os.environ.get("TI_OFFLINE_CACHE_MAX_SIZE_OF_FILES"):   # Taichi reads it itself, and warns if both say
        options["offline_cache_max_size_of_files"] = OFFLINE_CACHE_BYTES
    if not os.environ.get("TI_LOG_LEVEL"):   # Taichi's own variable, if set, says how much it prints
        options["log_level"] = ti.WARN
    if deterministic:
        options["cpu_max_num_threads"] = 1
    if cache_dir is not None:
        options["offline_cache_file_path"] = str(cache_dir)
    notes = []

    def note(text):
        notes.append(text)
        print(f"note: {text}", file=sys.stderr)

    lighten_kernel_debug_info()
    requested = arch
    if deterministic and arch != "cpu":
        note("--deterministic runs on one cpu thread")
        arch = "cpu"
    forget_arrays()   # the last program's arrays must not outlive it (sim.arrays says why)
    try:
        ti.init(arch=backends[arch], **options)
        if arch != "cpu" and impl.current_cfg().arch == ti.cpu:
            note(f"backend {arch} is not available here; running on cpu")
    except Exception as error:  # a missing driver shows up in many forms
        note(f"backend {arch} failed ({error}); running on cpu")
        ti.init(arch=ti.cpu, **options)
    info = dict(requested=requested, backend=current_arch_name(), precision=precision,
                note="; ".join(notes) or None, taichi=".".join(str(v) for v in ti.__version__))
    _started.update(key=key, runtime=impl.get_runtime(), info=info)
    return dict(info)
