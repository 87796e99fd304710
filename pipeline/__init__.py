"""Marangoni pipeline: scene description, asset import (USD/OBJ), cached stages, VDB/USD export, CLI.

Stages (DESIGN.md section 4): import -> voxelize -> emit -> simulate -> surface -> export, each a pure
function of its inputs cached under a content key (:mod:`pipeline.cache`, :mod:`pipeline.stages`).
"""
