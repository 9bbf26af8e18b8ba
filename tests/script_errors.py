"""Bad command lines of an experiment script, all in one subprocess: one import of the script (and JAX) for
every case, instead of one per case; each case gets its own exit status and standard error.

Used by the bad-option tests of ``tests/test_paper_experiments.py`` and ``tests/test_experiments_small.py``.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

_DRIVER = """
import contextlib, importlib, io, json, sys
main = importlib.import_module({module!r}).main
results = []
for argv in json.loads(sys.stdin.read()):
    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        try:
            status = main(argv)
        except SystemExit as stop:
            status = stop.code
    results.append([status, err.getvalue()])
print(json.dumps(results))
"""


def bad_option_results(script: str, cases: list[list[str]], timeout_s: float = 300.0) -> list[tuple[int, str]]:
    """``(exit status, stderr)`` of ``experiments/<script>`` (its command, ``ris_jax.commands.<name>``) called as
    ``main(argv)`` for each ``argv`` of ``cases``.

    ``main`` runs as the command line does (argparse errors and ``common.fail`` raise ``SystemExit``); the
    cases share one process, so a case that got past the option checks would run, and its test fail.
    """
    driver = _DRIVER.format(module=f"ris_jax.commands.{Path(script).stem}")
    proc = subprocess.run(
        [sys.executable, "-c", driver],
        input=json.dumps(cases),
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=timeout_s,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    return [(status, err) for status, err in json.loads(proc.stdout.strip().splitlines()[-1])]
