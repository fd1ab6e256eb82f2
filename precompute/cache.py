"""Disk cache of precompute results: content-addressed, checksummed, written atomically.

A file is named by the sha256 of everything the result depends on, and carries
a sha256 of its own payload: a truncated, corrupt or foreign file is detected
on load and the caller recomputes; it is never trusted.
"""
import glob
import hashlib
import os
import tempfile
import zipfile

import numpy as np


_HERE = os.path.dirname(os.path.abspath(__file__))
# The element math the sub-problems use lives beside the tree; it is part of the procedure too.
SHAPE_SOURCE = os.path.join(os.path.dirname(_HERE), "hierarchy", "shape.py")


def source_digest(folder=_HERE, extra=(SHAPE_SOURCE,)):
    """sha256 hex digest of the Python sources in ``folder`` and the files ``extra``: the code
    that computes the constants. Any edit to it makes old cache files miss, with no version
    to bump by hand."""
    digest = hashlib.sha256()
    for path in sorted(glob.glob(os.path.join(folder, "*.py"))) + list(extra):
        digest.update(os.path.basename(path).encode())
        with open(path, "rb") as handle:
            digest.update(handle.read())
    return digest.hexdigest()


SOURCE_DIGEST = source_digest()


def cache_key(tree, fine_C, fine_D, linear_tol, samples, symmetry):
    """sha256 hex digest of the precompute's own code, the tree's rest geometry, tets and
    element order (its quadratic node lists), the fine materials and the parameters."""
    digest = hashlib.sha256()
    digest.update(f"precompute code {SOURCE_DIGEST}".encode())
    arrays = (np.asarray(tree.vertex_rest, dtype=np.float64), np.asarray(tree.tet_vertices, dtype=np.int64),
              np.asarray(tree.level_tet_count, dtype=np.int64), np.asarray(fine_C, dtype=np.float64),
              np.asarray(fine_D, dtype=np.float64),
              np.asarray(tree.tet_nodes if tree.quadratic else np.zeros(0), dtype=np.int64))
    for array in arrays:
        _update(digest, np.ascontiguousarray(array))
    order = "quadratic" if tree.quadratic else "linear"
    digest.update(repr((float(linear_tol), int(samples), bool(symmetry), order)).encode())
    return digest.hexdigest()


def _update(digest, array):
    digest.update(f"{array.dtype.str}{array.shape}".encode())
    if array.size:   # an empty array (a one-level tree has no coarse constants) has no bytes to view
        digest.update(memoryview(array).cast("B"))  # the bytes in place, no copy


def _payload_checksum(arrays):
    digest = hashlib.sha256()
    for name in sorted(arrays):
        digest.update(name.encode())
        _update(digest, np.ascontiguousarray(arrays[name]))
    return np.frombuffer(digest.digest(), dtype=np.uint8)


def cache_path(cache_dir, key):
    return os.path.join(cache_dir, f"precompute_{key[:40]}.npz")


def save(cache_dir, key, arrays):
    """Write ``arrays`` (name -> ndarray, no objects) to the cache, atomically. Returns the path."""
    os.makedirs(cache_dir, exist_ok=True)
    path = cache_path(cache_dir, key)
    payload = dict(arrays)
    payload["cache_key"] = np.frombuffer(key.encode(), dtype=np.uint8)
    payload["checksum"] = _payload_checksum(payload)
    fd, tmp = tempfile.mkstemp(dir=cache_dir, prefix=".precompute_", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as stream:
            np.savez(stream, **payload)
            stream.flush()
            os.fsync(stream.fileno())
        os.replace(tmp, path)  # readers see the old file or the whole new one, never half of it
    except BaseException:
        if os.path.exists(tmp):
            os.remove(tmp)
        raise
    return path


def load(cache_dir, key, log):
    """The cached arrays for ``key``, or None (missing, unreadable, or failing its checksum: logged)."""
    path = cache_path(cache_dir, key)
    if not os.path.exists(path):
        return None
    try:
        with np.load(path, allow_pickle=False) as archive:
            arrays = {name: archive[name] for name in archive.files}
    except (OSError, ValueError, EOFError, KeyError, SyntaxError, zipfile.BadZipFile) as error:
        log(f"precompute: cache file {path} is unreadable ({type(error).__name__}: {error}); recomputing")
        return None
    stored = arrays.pop("checksum", None)
    if stored is None or not np.array_equal(stored, _payload_checksum(arrays)):
        log(f"precompute: cache file {path} fails its checksum (corrupt); recomputing")
        return None
    stored_key = bytes(arrays.pop("cache_key", np.zeros(0, dtype=np.uint8))).decode(errors="replace")
    if stored_key != key:   # the key covers the code too (SOURCE_DIGEST)
        log(f"precompute: cache file {path} belongs to other inputs; recomputing")
        return None
    return arrays
