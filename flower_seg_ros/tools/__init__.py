"""Offline tools behind the ``flower-seg`` command line, one module per sub-command."""
