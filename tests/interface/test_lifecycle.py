"""What every daemon does at start: the heap it built is left out of later collections."""

from __future__ import annotations

import gc
import weakref

from gpn_hil.interface.lifecycle import freeze_startup_heap


class Node:
    """A reference cycle: only the cyclic collector frees it."""

    def __init__(self) -> None:
        self.me = self


def test_the_startup_heap_is_frozen_and_later_garbage_still_collected() -> None:
    before = Node()
    try:
        freeze_startup_heap()
        assert gc.get_freeze_count() > 0
        # What was alive at the freeze is never collected again, even once it is garbage...
        frozen = weakref.ref(before)
        del before
        gc.collect()
        assert frozen() is not None
        # ...and what is made after it still is.
        later = weakref.ref(Node())
        gc.collect()
        assert later() is None
    finally:
        gc.unfreeze()
