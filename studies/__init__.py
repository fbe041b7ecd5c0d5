"""Studies: measurements whose output is a committed result under studies/results/.

Each module is a script run from the repository root as ``python -m studies.<name>`` (see
studies/README.md); ``studies.ledger`` keeps a study's per-run records beside its tables.
"""
