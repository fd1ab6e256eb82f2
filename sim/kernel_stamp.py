"""Saying when the kernels are about to compile: a stamp per kernel configuration.

Taichi 1.7 cannot tell whether a kernel is in its offline cache before building the kernel's
IR, which is most of the work; so the first run of a configuration (element order, float
type, backend, thread count and the kernels' source) prints one line first, and leaves a
stamp in Taichi's cache folder when it ends. Later runs find the stamp and print nothing.
A stamp that is gone (a cleaned cache) only brings the line back.
"""
import atexit
import hashlib
import os
import sys
from pathlib import Path

import taichi as ti
from taichi.lang import impl

from sim.backend import current_arch_name

# The modules whose kernels and functions a run compiles: their source is part of the key.
KERNEL_SOURCES = ("active_set.py", "backend.py", "contact.py", "forces.py", "prescribed.py", "pressure.py",
                  "step.py", "switching.py", "elements/linear.py", "elements/quadratic.py", "elements/stress.py")
SIM_DIR = Path(__file__).resolve().parent
# About how long the first run compiles them on a 2-core CPU (bench/compile_times.py measures it).
COLD_COMPILE_ESTIMATE_S = 30

_announced = set()


def configuration(element):
    """(element order, precision, backend, threads) of the running program, for messages and the key."""
    config = impl.current_cfg()
    precision = "f64" if config.default_fp == ti.f64 else "f32"
    return element, precision, current_arch_name(), int(config.cpu_max_num_threads)


def stamp_path(element):
    """The stamp file of this configuration in Taichi's offline cache folder."""
    digest = hashlib.sha256()
    digest.update(repr((ti.__version__, configuration(element))).encode())
    for name in KERNEL_SOURCES:
        digest.update((SIM_DIR / name).read_bytes())
    folder = Path(impl.current_cfg().offline_cache_file_path)
    return folder / f"adaptive-fem-kernels-{digest.hexdigest()[:20]}.stamp"


def announce_compiling(element, out=sys.stdout):
    """Print the compile line when this configuration's kernels are not cached yet (once a
    process), and stamp them as cached when the process ends. Returns whether it printed."""
    path = stamp_path(element)
    if path in _announced or not impl.current_cfg().offline_cache:
        return False
    _announced.add(path)
    if path.exists():
        return False
    order, precision, backend, _ = configuration(element)
    arch = "cpu" if backend in ("x64", "arm64") else backend
    print(f"compiling kernels ({order}, {precision}, {arch}): first run on this machine, about "
          f"{COLD_COMPILE_ESTIMATE_S} s; cached afterwards", file=out, flush=True)
    atexit.register(_write_stamp, path)
    return True


def _write_stamp(path):
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        temporary = path.with_suffix(f".{os.getpid()}.tmp")
        temporary.write_text("kernels of this configuration are in Taichi's cache\n")
        os.replace(temporary, path)
    except OSError:   # a read-only cache folder: the line prints again next time
        pass
