"""Runner.imap: results in task order while at most a window of tasks is in flight."""

from __future__ import annotations

from fasttok.parallel.engine import Engine, Runner, ordered_window


def _square(x: int) -> int:
    return x * x


def test_ordered_window_yields_in_order_and_bounds_what_is_in_flight():
    submitted: list[int] = []
    in_flight_at_yield: list[int] = []

    def submit(i: int) -> int:
        submitted.append(i)
        return i

    def wait_some(pending: set) -> tuple[list, set]:
        last = max(pending)  # finish out of order: the newest first
        return [(last, last * 10)], pending - {last}

    out = []
    for r in ordered_window(20, submit, wait_some, lambda p: None, window=3):
        in_flight_at_yield.append(len(submitted) - len(out))
        out.append(r)
    assert out == [10 * i for i in range(20)]
    assert submitted == list(range(20))
    assert max(in_flight_at_yield) <= 3


def test_ordered_window_cancels_the_rest_on_an_error():
    cancelled: list[set] = []

    def wait_some(pending: set) -> tuple[list, set]:
        raise RuntimeError("task failed")

    gen = ordered_window(5, lambda i: i, wait_some, lambda p: cancelled.append(set(p)), window=2)
    try:
        next(gen)
    except RuntimeError:
        pass
    assert cancelled and cancelled[0] == {0, 1}


def test_runner_imap_on_two_processes_keeps_task_order():
    tasks = [(_square, (i,)) for i in range(30)]
    with Runner(Engine("local", 2)) as runner:
        assert list(runner.imap(tasks)) == [i * i for i in range(30)]
        assert runner.run(tasks[:5]) == [0, 1, 4, 9, 16]
