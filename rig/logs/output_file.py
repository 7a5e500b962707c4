"""Output files that are whole or absent: an export or a recovery that fails part way (an
error, a damaged log, Ctrl-C) leaves no half file that looks whole, and an existing file stays
as it was unless a new one was written in full.

Whether an existing file may be overwritten at all is the caller's rule (the commands refuse
one without ``--force``, rig.cli.args.refuse_existing); this module only makes the write
whole.

Call sequence: ``with whole_or_absent(path) as partial:`` write ``partial`` (and close it) ->
on leaving without an exception it replaces ``path`` at once (os.replace); on an exception it is
removed and the exception goes on.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

PathLike = str | os.PathLike[str]


@contextmanager
def whole_or_absent(path: PathLike) -> Iterator[Path]:
    """A file to write in place of ``path``: in the same directory (so the replace is one
    rename) and ending with the same name (a writer that picks its format by the suffix, as
    python-can's do, picks the same). A symlink at ``path`` keeps pointing where it did: the
    file it names is the one replaced."""
    target = Path(os.path.realpath(path))
    partial = target.with_name(f".partial-{os.getpid()}-{target.name}")
    try:
        yield partial
        os.replace(partial, target)
    except BaseException:
        partial.unlink(missing_ok=True)
        raise
