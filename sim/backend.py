"""Starting Taichi: the one ``ti.init`` of the command line, the benchmark and the tools."""
import os
import sys

# Bytes of compiled kernels Taichi's offline cache keeps before it drops the least recently used
# quarter (Taichi's default is 100 MB, less than a few scenes' layouts need; the Makefile sets the
# same through TI_OFFLINE_CACHE_MAX_SIZE_OF_FILES for every ti.init of the tests).
OFFLINE_CACHE_BYTES = int(os.environ.get("TI_OFFLINE_CACHE_MAX_SIZE_OF_FILES", 2 ** 30))   # an int32 in Taichi


def lighten_kernel_debug_info():
    """Makes the source position Taichi records for each statement of a kernel it builds cheap.

    Taichi 1.7 formats, for every statement of every kernel it materializes, an excerpt of the
    source with a caret line under the statement, through textwrap, to have it ready for an
    error message; it does so even when the kernel then loads from the offline cache. Measured
    here on the bench's stiff cantilever (3 levels, adaptive quadratic, kernels cached): 27 of
    the 41 s its Run took to set up, 13.5 s with this. The position keeps the file, the line, the
    function and the source line, without the caret. It is not part of the kernels' cache keys
    (a kernel whose lines moved loads from the cache), so cached kernels still load. Done once,
    on importing ``sim``; a Taichi without this hook is left alone."""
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


def init_taichi(arch="cpu", precision="f32", deterministic=False):
    """ti.init on the requested backend; the CPU, with a note on stderr, when it is not available.

    arch: "cpu", "cuda", "vulkan" or "metal"; precision: "f32" or "f64", the fields' float type;
    deterministic: one CPU thread, so that runs repeat bitwise whatever the thread count.
    Returns a dict: requested (arch), backend (what runs), precision, note (the text printed,
    or None), taichi (version "1.7.4").
    """
    import taichi as ti

    fp = ti.f64 if precision == "f64" else ti.f32
    backends = dict(cpu=ti.cpu, cuda=ti.cuda, vulkan=ti.vulkan, metal=ti.metal)
    threads = dict(cpu_max_num_threads=1) if deterministic else {}
    notes = []

    def note(text):
        notes.append(text)
        print(f"note: {text}", file=sys.stderr)

    requested = arch
    if deterministic and arch != "cpu":
        note("--deterministic runs on one cpu thread")
        arch = "cpu"
    try:
        ti.init(arch=backends[arch], default_fp=fp, offline_cache=True, log_level=ti.WARN,
                offline_cache_max_size_of_files=OFFLINE_CACHE_BYTES, **threads)
        if arch != "cpu" and ti.lang.impl.current_cfg().arch == ti.cpu:
            note(f"backend {arch} is not available here; running on cpu")
    except Exception as error:  # a missing driver shows up in many forms
        note(f"backend {arch} failed ({error}); running on cpu")
        ti.init(arch=ti.cpu, default_fp=fp, offline_cache=True, log_level=ti.WARN,
                offline_cache_max_size_of_files=OFFLINE_CACHE_BYTES, **threads)
    actual = ti.lang.impl.current_cfg().arch
    return dict(requested=requested, backend=str(actual).split(".")[-1], precision=precision,
                note="; ".join(notes) or None, taichi=".".join(str(v) for v in ti.__version__))
