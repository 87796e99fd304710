"""Marangoni pipeline: scene description, asset import (USD/OBJ), cached stages, VDB/USD export, CLI.

Stages (docs/architecture.md §4): import -> voxelize -> emit -> simulate -> surface -> export, each a pure
function of its inputs cached under a content key (:mod:`pipeline.cache`, :mod:`pipeline.stages`).
"""
