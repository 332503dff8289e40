"""Helpers shared by the tests of bad input and faults: the CLI's exit
status as the console script gives it, the one-line error contract, and a
folder that nobody (root included) can write."""

import os
import subprocess

import jaxgran.cli as cli


def cli_status(argv):
    """cli.main as the console script runs it: the exit status either way."""
    try:
        return cli.main(argv)
    except SystemExit as e:
        return e.code


def one_line(err):
    """The single non-empty line of ``err``; fails on a traceback or more lines."""
    assert "Traceback" not in err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1, err
    return lines[0]


def unwritable_folder(folder):
    """Make ``folder`` unwritable, for root too (chattr +i); None when this
    machine cannot (then call writable_again)."""
    folder.chmod(0o555)
    if os.geteuid() == 0:
        if subprocess.run(["chattr", "+i", str(folder)], capture_output=True).returncode != 0:
            return None
    try:
        (folder / "probe").write_text("")
    except OSError:
        return folder
    (folder / "probe").unlink()
    return None


def writable_again(folder):
    if os.geteuid() == 0:
        subprocess.run(["chattr", "-i", str(folder)], capture_output=True)
    folder.chmod(0o755)
