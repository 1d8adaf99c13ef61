"""Run a test's work on several threads at once and re-raise what any of them raised."""
from __future__ import annotations

import threading


def run_on_threads(work, n: int = 4) -> None:
    """``work(k)`` for k = 0..n-1, each on its own thread, all started before any is joined; the
    first error (an assertion included) is raised on the calling thread."""
    errors = []

    def guarded(k):
        try:
            work(k)
        except BaseException as e:      # reported on the test's thread below
            errors.append(e)

    threads = [threading.Thread(target=guarded, args=(k,)) for k in range(n)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    if errors:
        raise errors[0]
