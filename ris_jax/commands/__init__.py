"""The command lines: each module's ``main(argv)``, installed as ``ris-jax-*`` commands (``[project.scripts]``,
``entry``) and run by the thin scripts of ``experiments/`` (``python experiments/sweep_beta.py`` is ``ris-jax-sweep``).

The top layer: it imports every layer below and none imports it. Importing this package, ``common`` or ``entry``
is light (no JAX): an entry point handles signals and serves a cached ``--help`` (``common.start``) before it
imports its command's module, and with it JAX.
"""
