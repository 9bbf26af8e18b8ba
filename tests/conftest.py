"""One persistent JAX compilation cache for the whole test session.

Set before any test module imports JAX, in the controller process, so the xdist workers and every script
a test starts inherit it: a program compiled once (a learner of a given config, a script's chunk program)
is loaded, not compiled again, by every later process that builds the same program under the same XLA
flags. A loaded program is the compiled one, so results are unchanged. A ``JAX_COMPILATION_CACHE_DIR``
set by the caller is used as it is and kept; the session's own folder is removed at its end.
"""

from __future__ import annotations

import os
import shutil
import tempfile

_OWN_CACHE = "JAX_COMPILATION_CACHE_DIR" not in os.environ
if _OWN_CACHE:
    os.environ["JAX_COMPILATION_CACHE_DIR"] = tempfile.mkdtemp(prefix="ris-jax-tests-jax-cache-")
# Cache every program: the tests' programs are small, most compile in well under JAX's default 1 s floor.
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0")


def pytest_unconfigure(config):
    if _OWN_CACHE and not hasattr(config, "workerinput"):  # the controller, after its workers have ended
        shutil.rmtree(os.environ["JAX_COMPILATION_CACHE_DIR"], ignore_errors=True)
