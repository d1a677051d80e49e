"""Running independent CLI invocations of one test at the same time."""

from concurrent.futures import ThreadPoolExecutor

AT_ONCE = 3  # 2 cores: each invocation is mostly Python starting up and importing, one core's work


def side_by_side(fn, items, at_once: int = AT_ONCE) -> list:
    """[fn(item) for item in items], `at_once` of them at a time (threads, for subprocesses)."""
    with ThreadPoolExecutor(max_workers=at_once) as pool:
        return list(pool.map(fn, items))
