"""What every daemon does at start and at its end: the heap it built is left out of later
collections; a session that will not close does not keep it from exiting."""

from __future__ import annotations

import gc
import subprocess
import sys
import weakref

from gpn_hil.interface.lifecycle import freeze_startup_heap

# A process that closes a fake session whose close takes CLOSE_S, allowing TIMEOUT_S for it.
CLOSING = """
import time
from gpn_hil.interface.lifecycle import close_or_exit

class Session:
    def close(self):
        time.sleep({close_s})

close_or_exit(Session(), timeout_s={timeout_s}, code=0)
print("went on after the close")
"""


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


def closing(close_s: float, timeout_s: float) -> subprocess.CompletedProcess[str]:
    script = CLOSING.format(close_s=close_s, timeout_s=timeout_s)
    return subprocess.run(
        [sys.executable, "-c", script], capture_output=True, text=True, timeout=300
    )


def test_a_session_that_will_not_close_ends_the_process_with_a_warning() -> None:
    # The close never ends within the test; the process ends at the timeout with status 0.
    done = closing(close_s=600, timeout_s=0.2)
    assert done.returncode == 0, done
    assert "did not close within 0.2 s" in done.stderr
    assert "went on" not in done.stdout


def test_a_session_that_closes_lets_the_process_go_on() -> None:
    done = closing(close_s=0, timeout_s=120)
    assert done.returncode == 0, done
    assert "went on after the close" in done.stdout and "did not close" not in done.stderr
