"""`ray_session.finished`: a task's refusal raised here as its own kind, the tasks left cancelled (a stand-in Ray)."""

import pytest

from openhype.core.errors import InputError, OutOfMemoryError
from openhype.core.ray_session import finished


class StandInRay:
    """The calls `finished` makes, over refs whose results are given: a value, or an exception a task raised."""

    class exceptions:
        class RayError(Exception):
            def __init__(self, cause):
                super().__init__(f"task failed: {cause!r}")
                self.cause = cause

    def __init__(self, results):
        self.results, self.cancelled = results, []

    def wait(self, pending, num_returns=1):
        return pending[:num_returns], pending[num_returns:]

    def get(self, ref):
        result = self.results[ref]
        if isinstance(result, BaseException):
            raise self.exceptions.RayError(result)
        return result

    def cancel(self, ref, force=False):
        self.cancelled.append(ref)


@pytest.mark.parametrize("refusal", [InputError("scene/images/a.png: unreadable"),
                                     OutOfMemoryError("out of memory: the cache needs 9.0 GiB")])
def test_a_tasks_refusal_is_raised_as_its_own_kind_and_the_rest_cancelled(refusal):
    ray = StandInRay({"a": 1, "b": refusal, "c": 3})
    got = []
    with pytest.raises(InputError) as raised:
        for ref, result in finished(ray, ["a", "b", "c"], str):
            got.append((ref, result))
    assert type(raised.value) is type(refusal) and str(raised.value) == str(refusal)
    assert got == [("a", 1)] and ray.cancelled == ["c"]


def test_any_other_failure_is_a_runtime_error_naming_the_task():
    ray = StandInRay({"a": ValueError("a bug")})
    with pytest.raises(RuntimeError, match="task a failed on Ray"):
        list(finished(ray, ["a"], lambda ref: f"task {ref}"))
