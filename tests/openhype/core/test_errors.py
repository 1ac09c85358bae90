"""`run_script` and `exit_code`: a script outside the CLI ends on bad input as the CLI does; out of memory exits 3."""

import sys

import pytest

from openhype.core.errors import EXIT_BAD_INPUT, EXIT_OUT_OF_MEMORY, InputError, OutOfMemoryError, exit_code, run_script


def test_an_input_error_is_one_line_and_exit_2_and_other_errors_pass(monkeypatch, capsys):
    monkeypatch.setattr(sys, "argv", ["/somewhere/bench_thing.py", "RUN"])

    def bad() -> None:
        raise InputError("RUN/autoencoder: missing")

    with pytest.raises(SystemExit) as ended:
        run_script(bad)
    assert ended.value.code == EXIT_BAD_INPUT
    assert capsys.readouterr().err == "bench_thing: error: RUN/autoencoder: missing\n"

    def broken() -> None:
        raise ValueError("a bug, not bad input")

    with pytest.raises(ValueError):
        run_script(broken)
    run_script(lambda: None)  # a main that succeeds returns


def test_out_of_memory_has_its_own_exit_code(monkeypatch, capsys):
    assert (EXIT_BAD_INPUT, EXIT_OUT_OF_MEMORY) == (2, 3)
    assert exit_code(InputError("x")) == EXIT_BAD_INPUT and exit_code(OutOfMemoryError("x")) == EXIT_OUT_OF_MEMORY
    monkeypatch.setattr(sys, "argv", ["bench_scale.py"])

    def too_big() -> None:
        raise OutOfMemoryError("out of memory: the cache needs 9.0 GiB, 1.0 GiB is available")

    with pytest.raises(SystemExit) as ended:
        run_script(too_big)
    assert ended.value.code == EXIT_OUT_OF_MEMORY
    assert capsys.readouterr().err.startswith("bench_scale: error: out of memory: ")
