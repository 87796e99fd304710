"""Registry of optional per-particle fields (temperature, concentration, phase, ...).

A *field* is an (N,) array carried by :class:`solver.state.Particles` in ``Particles.fields`` next to
the core arrays. Everything that moves, copies, splits or stores particles (sorting, emission,
:mod:`solver.surface.resample` split/merge, checkpoints, export) follows the fields through their
:class:`FieldSpec`, without knowing any of them. A physics module adds a field by registering it once
at import time::

    from solver.fields import FieldSpec, register
    register(FieldSpec("salinity", "kg/kg", np.float64, 0.0, "mass_average"))

Merge rules (what :func:`solver.surface.resample.merge` does when split children go back into their parent):

* ``"mass_average"`` — an intensive quantity: split copies the parent's value to its children; merge
  takes the mass-weighted average Σ m_k a_k / Σ m_k of the children (so Σ m a is conserved to
  round-off, and a parent whose children all hold the same value gets exactly that value back);
* ``"parent"`` — a label (phase, emitter tag): split copies it, merge keeps the parent row's value.

Built-in fields:

==================  =======  =======  ========  =============  ================================================
name                unit     dtype    default   merge          meaning
==================  =======  =======  ========  =============  ================================================
``temperature``     K        float64  293.15    mass_average   temperature
``concentration``   1        float64  0.0       mass_average   mass fraction of a solute / dye
``phase``           label    int32    0         parent         phase label (0 = liquid; melting, solidifying)
``surface_tension`` N/m      float64  none      mass_average   per-particle surface tension coefficient k,
                                                               replacing the material's constant value
``melt``            1        float64  0.0       mass_average   melt fraction f of a melting material
                                                               (0 solid, 1 liquid; :mod:`solver.phase`)
``wetted``          label    int32    0         parent         1 on a liquid particle touching a support, set
                                                               at each frame's end for shading
                                                               (:mod:`solver.surface.contact_state`)
==================  =======  =======  ========  =============  ================================================

``surface_tension`` has no default (``default=None``): a particle set that lacks it cannot be joined to
one that has it (:meth:`Particles.concatenate` raises), because no single number is right for every
material; the pipeline fills it for every emitter (an emitter's own value, else its material's).
"""
from __future__ import annotations

import math
import re
from dataclasses import dataclass

import numpy as np

from solver.errors import InputError

MASS_AVERAGE = "mass_average"
PARENT = "parent"
MERGE_RULES = (MASS_AVERAGE, PARENT)

DTYPES = (np.float64, np.int32)

CORE_NAMES = ("x", "v", "C", "J", "mass", "vol0", "material", "ids", "F")
"""Names of the core particle arrays (:attr:`solver.state.Particles.ARRAYS`): no field may take them."""

RESERVED_NAMES = CORE_NAMES + ("frame", "time", "next_id", "fields")
"""Names a field may not take: the core arrays and the checkpoint's own entries."""

_NAME_RE = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")


@dataclass(frozen=True)
class FieldSpec:
    """Description of one per-particle field.

    Attributes
    ----------
    name : identifier, also its name in checkpoints (``state.####.npz``), VDB grids and USD primvars
    unit : SI unit for documentation ("K", "N/m", "1" for dimensionless, "-" for labels)
    dtype : ``np.float64`` or ``np.int32``
    default : value of particles that do not set it (joined to particles that do), or None when the
        field has no sensible default (joining then raises :class:`InputError`)
    merge : "mass_average" (intensive, float only) or "parent" (labels; any dtype)
    doc : one line of what it is
    """

    name: str
    unit: str
    dtype: type
    default: float | int | None
    merge: str
    doc: str = ""

    def __post_init__(self):
        if not isinstance(self.name, str) or not _NAME_RE.match(self.name):
            raise InputError(f"particle field name {self.name!r} must be an identifier (letters, digits, _)")
        if self.name in RESERVED_NAMES:
            raise InputError(f"particle field name {self.name!r} is reserved (core particle arrays and checkpoint "
                             f"entries: {', '.join(RESERVED_NAMES)}); choose another name")
        dt = np.dtype(self.dtype).type
        if dt not in DTYPES:
            raise InputError(f"particle field '{self.name}': dtype must be float64 or int32, got {np.dtype(self.dtype)}")
        object.__setattr__(self, "dtype", dt)
        if self.merge not in MERGE_RULES:
            raise InputError(f"particle field '{self.name}': merge must be one of {', '.join(MERGE_RULES)}, got "
                             f"{self.merge!r}")
        if self.merge == MASS_AVERAGE and dt is not np.float64:
            raise InputError(f"particle field '{self.name}': a mass-averaged field must be float64 (an int32 label "
                             "uses merge='parent')")
        if self.default is not None:
            if isinstance(self.default, bool) or not isinstance(self.default, (int, float, np.number)):
                raise InputError(f"particle field '{self.name}': default must be a number or None, got "
                                 f"{self.default!r}")
            if not math.isfinite(float(self.default)):
                raise InputError(f"particle field '{self.name}': default must be finite, got {self.default!r}")
            if dt is np.int32 and float(self.default) != int(self.default):
                raise InputError(f"particle field '{self.name}': an int32 field needs an integer default, got "
                                 f"{self.default!r}")

    @property
    def is_float(self) -> bool:
        return self.dtype is np.float64

    def full(self, n: int, value=None) -> np.ndarray:
        """(n,) array of ``value`` (default: :attr:`default`) in the field's dtype."""
        if value is None:
            value = self.default
        if value is None:
            raise InputError(f"particle field '{self.name}' has no default value: set it for every particle "
                             "(e.g. on every emitter) or for none")
        return np.full(n, self.coerce_scalar(value), self.dtype)

    def coerce_scalar(self, value):
        """``value`` as a scalar of the field's dtype; :class:`InputError` for NaN/inf or a non-integer label."""
        if isinstance(value, bool) or not isinstance(value, (int, float, np.number)):
            raise InputError(f"particle field '{self.name}' [{self.unit}]: expected a number, got {value!r}")
        if not math.isfinite(float(value)):
            raise InputError(f"particle field '{self.name}' [{self.unit}]: value must be finite, got {value!r}")
        if self.dtype is np.int32:
            if float(value) != int(value):
                raise InputError(f"particle field '{self.name}' is an integer label; got {value!r}")
            return np.int32(value)
        return np.float64(value)

    def coerce(self, values, n: int) -> np.ndarray:
        """``values`` (a number or an (n,) array) as a contiguous (n,) array of the field's dtype.

        Raises :class:`InputError` naming the field on a wrong shape, NaN/inf (float fields) or
        non-integer values (int32 fields)."""
        if np.ndim(values) == 0:
            return np.full(n, self.coerce_scalar(values.item() if hasattr(values, "item") else values), self.dtype)
        a = np.asarray(values)
        if a.shape != (n,):
            raise InputError(f"particle field '{self.name}' has shape {a.shape}, expected ({n},) (one value per "
                             "particle)")
        if a.dtype.kind not in "fiu":
            raise InputError(f"particle field '{self.name}' must be numeric, got dtype {a.dtype}")
        if a.dtype.kind == "f" and not np.isfinite(a).all():
            i = int(np.flatnonzero(~np.isfinite(a))[0])
            raise InputError(f"particle field '{self.name}' is not finite at row {i}: {a[i]}")
        if self.dtype is np.int32 and a.dtype.kind == "f":
            if (a != np.round(a)).any():
                raise InputError(f"particle field '{self.name}' is an integer label; got non-integer values")
        return np.ascontiguousarray(a, self.dtype)


class FieldRegistry:
    """name -> :class:`FieldSpec` of every known particle field (module instance :data:`FIELDS`)."""

    def __init__(self, specs=()):
        self._specs: dict = {}
        for s in specs:
            self.register(s)

    def register(self, spec: FieldSpec) -> FieldSpec:
        """Add ``spec``; registering the same spec again is a no-op (module re-imports), a different spec
        under a known name is an :class:`InputError`. Returns the spec."""
        if not isinstance(spec, FieldSpec):
            raise InputError(f"register() needs a FieldSpec, got {type(spec).__name__}")
        old = self._specs.get(spec.name)
        if old is not None and old != spec:
            raise InputError(f"particle field '{spec.name}' is already registered as {old}; "
                             "a field is registered once (choose another name)")
        self._specs[spec.name] = spec
        return spec

    def spec(self, name: str) -> FieldSpec:
        """The spec of ``name``; :class:`InputError` naming it and listing the known fields otherwise."""
        try:
            return self._specs[name]
        except (KeyError, TypeError):
            raise InputError(f"unknown particle field {name!r}; known fields: {', '.join(self.names())}") from None

    def names(self) -> tuple:
        return tuple(sorted(self._specs))

    def __contains__(self, name) -> bool:
        return name in self._specs

    def __iter__(self):
        return iter(self.names())

    def __len__(self) -> int:
        return len(self._specs)


FIELDS = FieldRegistry([
    FieldSpec("temperature", "K", np.float64, 293.15, MASS_AVERAGE, "temperature"),
    FieldSpec("concentration", "1", np.float64, 0.0, MASS_AVERAGE, "mass fraction of a solute or dye"),
    FieldSpec("phase", "-", np.int32, 0, PARENT, "phase label (0 = liquid)"),
    FieldSpec("surface_tension", "N/m", np.float64, None, MASS_AVERAGE,
              "per-particle surface tension coefficient k, replacing the material's constant value"),
    FieldSpec("melt", "1", np.float64, 0.0, MASS_AVERAGE, "melt fraction f of a melting material (0 solid, 1 liquid)"),
    FieldSpec("wetted", "-", np.int32, 0, PARENT, "1 on a liquid particle touching a wall or collider (frame end)"),
])
"""The registry every particle container consults."""


def register(spec: FieldSpec) -> FieldSpec:
    """Register ``spec`` in :data:`FIELDS` (see :meth:`FieldRegistry.register`)."""
    return FIELDS.register(spec)


def spec(name: str) -> FieldSpec:
    """The :class:`FieldSpec` of ``name`` in :data:`FIELDS`; :class:`InputError` for unknown names."""
    return FIELDS.spec(name)
