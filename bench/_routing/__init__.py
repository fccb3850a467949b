"""The phases of ``bench/routes.py``, apart from the script that runs them.

A helper package, not a bench (its name starts with ``_``, so neither CI nor
``make bench`` runs it): the building generator, the cached database, the
in-process and through-the-API measurements, the edit probe and the report.
"""
