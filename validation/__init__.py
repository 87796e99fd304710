"""Validation and benchmark scenes shared by ``tests/`` and ``tools/`` (importable, no ``sys.path``
edits): each module builds one scene and measures what its checks compare.

* :mod:`validation.dam_break` — stiff 2D dam break, surge front against Martin & Moyce 1952.
* :mod:`validation.drop` — 3D oscillating drop (l = 2) under surface tension, frequency fit.
* :mod:`validation.block3d` — the 3D dam-break block of the transfer benchmark.
"""
