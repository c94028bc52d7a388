"""What the CLI tests share: run ``main`` as the shell would, read its one-line error."""

from mfpc_casadi.cli import main


def run_cli(argv) -> int:
    """``main(argv)``'s exit code, argparse's own ``SystemExit`` included."""
    try:
        return main(argv)
    except SystemExit as exc:  # argparse's own errors
        return exc.code


def one_error_line(capsys) -> str:
    """The captured stderr, asserted to be one line."""
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1, err
    return err
