"""Starting Taichi: the one ``ti.init`` of the command line, the benchmark and the tools."""
import os
import sys

# Bytes of compiled kernels Taichi's offline cache keeps before it drops the least recently used
# quarter (Taichi's default is 100 MB, less than a few scenes' layouts need; the Makefile sets the
# same through TI_OFFLINE_CACHE_MAX_SIZE_OF_FILES for every ti.init of the tests).
OFFLINE_CACHE_BYTES = int(os.environ.get("TI_OFFLINE_CACHE_MAX_SIZE_OF_FILES", 2 ** 30))   # an int32 in Taichi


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
