"""Progress of the set-up's slow steps (voxelizing, refining, precomputing) on a terminal."""
import sys

from tqdm import tqdm

SHOW_AFTER_S = 1.0   # steps that finish sooner show nothing


def progress(iterable, what, total=None):
    """``iterable``, with a bar, a rate and a time estimate on stderr once the step has run for
    SHOW_AFTER_S; only on a terminal (logs and pipes stay quiet), and cleared when it ends."""
    return tqdm(iterable, desc=what, total=total, delay=SHOW_AFTER_S, disable=not sys.stderr.isatty(),
                leave=False, file=sys.stderr, dynamic_ncols=True)
