"""Content-addressed stage cache: keys, manifests, atomic writes, checksummed checkpoints.

Layout (``CACHE`` is ``--cache``, default ``./cache``)::

    CACHE/<stage>/<key[:12]>/manifest.json     key inputs, files with sha256, per-frame entries
    CACHE/<stage>/<key[:12]>/...               the stage's outputs
    CACHE/<scene>.usda                         top-level stage of the latest bake (sublayers export)
    CACHE/bake.json                            the last bake: scene source, stage keys

A stage key is sha256 over canonical JSON (``sort_keys``, compact separators) of the stage's config
subsection, the content hashes of its input files, the keys of the stages it reads and the code
version (hash of the source files the stage runs plus library versions). Every file is written under a
temporary name in its destination folder and ``os.replace``-d into place, so a crash (even SIGKILL)
leaves the previous file or none; stale temporaries (``.*.tmp``) are removed when a stage folder is
opened again. A frame counts as done only when the manifest lists it with a checksum that matches.
"""
from __future__ import annotations

import fcntl
import hashlib
import io
import json
import os
import tempfile

import numpy as np

from .errors import CacheError, CacheLocked

TMP_SUFFIX = ".tmp"


def canonical_json(obj) -> bytes:
    """Canonical JSON bytes (sorted keys, no whitespace) used for hashing."""
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), ensure_ascii=True).encode()


def sha256_bytes(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def sha256_file(path: str) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def stage_key(stage: str, config, inputs: dict, upstream: dict, code: str) -> tuple[str, dict]:
    """(hex key, key document) for a stage; the document is stored in the manifest."""
    doc = {"stage": stage, "config": config, "inputs": inputs, "upstream": upstream, "code": code}
    return sha256_bytes(canonical_json(doc)), doc


def code_version(modules, extra: dict) -> str:
    """Hash of the given modules' source files plus ``extra`` (library versions)."""
    h = hashlib.sha256()
    for mod in modules:
        path = mod.__file__
        h.update(os.path.basename(path).encode())
        with open(path, "rb") as f:
            h.update(f.read())
    h.update(canonical_json(extra))
    return h.hexdigest()[:16]


def tmp_path(path: str, keep_ext: bool = False) -> str:
    """A unique temporary path next to ``path`` (same folder, so ``os.replace`` is atomic).

    Named ``.<name>.<random>.tmp`` (plus ``path``'s extension with ``keep_ext``, for writers such as
    USD that pick the format from it); :func:`is_tmp` recognises these names.
    """
    folder = os.path.dirname(os.path.abspath(path))
    ext = os.path.splitext(path)[1] if keep_ext else ""
    fd, tmp = tempfile.mkstemp(prefix="." + os.path.basename(path) + ".", suffix=TMP_SUFFIX + ext, dir=folder)
    os.close(fd)
    os.chmod(tmp, 0o666 & ~_umask())  # mkstemp makes 0600; cache files are shared like normal files
    return tmp


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def is_tmp(name: str) -> bool:
    """True for a temporary file name made by :func:`tmp_path` (left behind by a crash)."""
    base = os.path.basename(name)
    return base.startswith(".") and (base.endswith(TMP_SUFFIX) or TMP_SUFFIX + "." in base)


def atomic_writer(path: str, write_fn, keep_ext: bool = True) -> None:
    """Call ``write_fn(tmp)`` to write a temporary file, then move it onto ``path`` atomically."""
    tmp = tmp_path(path, keep_ext=keep_ext)
    try:
        write_fn(tmp)
        with open(tmp, "rb+") as f:
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def atomic_write_bytes(path: str, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically (fsync'd temporary, then ``os.replace``)."""
    tmp = tmp_path(path)
    try:
        with open(tmp, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def write_if_changed(path: str, data: bytes) -> bool:
    """Atomically write ``data`` unless ``path`` already holds exactly it; True when written."""
    try:
        with open(path, "rb") as f:
            if f.read() == data:
                return False
    except FileNotFoundError:
        pass
    atomic_write_bytes(path, data)
    return True


def npz_bytes(arrays: dict) -> bytes:
    """Uncompressed ``.npz`` bytes of ``arrays``, byte-for-byte deterministic (sorted keys, fixed zip
    entry dates), readable with ``numpy.load``."""
    import zipfile

    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", compression=zipfile.ZIP_STORED) as z:
        for k in sorted(arrays):
            b = io.BytesIO()
            a = np.asarray(arrays[k])  # (ascontiguousarray would turn 0-d scalars into shape (1,))
            np.lib.format.write_array(b, a if a.flags.c_contiguous else a.copy(order="C"), allow_pickle=False)
            info = zipfile.ZipInfo(k + ".npy", date_time=(1980, 1, 1, 0, 0, 0))
            z.writestr(info, b.getvalue())
    return buf.getvalue()


def load_npz_verified(path: str, sha256: str, what: str, hint: str = "") -> dict:
    """Load an ``.npz`` only if its sha256 matches ``sha256``; raise :class:`CacheError` otherwise.

    The bytes are read once, checked, then parsed from memory, so a file that changes between the
    check and the load cannot be loaded.
    """
    try:
        with open(path, "rb") as f:
            data = f.read()
    except OSError as exc:
        raise CacheError(f"{path}: cannot read {what}: {exc}") from None
    got = sha256_bytes(data)
    if got != sha256:
        raise CacheError(f"{path}: {what} is corrupted or truncated (sha256 {got[:12]}..., manifest says "
                         f"{sha256[:12]}...); it was not loaded. " + (hint or "Delete it and bake again"))
    with np.load(io.BytesIO(data), allow_pickle=False) as z:
        return {k: z[k] for k in z.files}


class StageDir:
    """One stage's output folder ``CACHE/<stage>/<key[:12]>`` and its manifest.

    The manifest (``manifest.json``) holds ``key``, ``key_doc``, ``complete``, ``files``
    (name -> sha256) and ``frames`` (str(frame) -> {file name -> sha256}). It is rewritten atomically
    and only when its content changes.
    """

    def __init__(self, root: str, stage: str, key: str, key_doc: dict):
        self.stage = stage
        self.key = key
        self.path = os.path.join(root, stage, key[:12])
        os.makedirs(self.path, exist_ok=True)
        self._clean_tmp()
        self.manifest = self._read_manifest() or {"stage": stage, "key": key, "key_doc": key_doc,
                                                   "complete": False, "files": {}, "frames": {}}
        if self.manifest.get("key") != key:
            raise CacheError(f"{self.path}: manifest belongs to key {self.manifest.get('key', '?')[:12]}, "
                             f"not {key[:12]}; delete the folder")

    def _clean_tmp(self) -> None:
        for dirpath, _, names in os.walk(self.path):
            for n in names:
                if is_tmp(n):
                    os.unlink(os.path.join(dirpath, n))

    def _read_manifest(self):
        p = os.path.join(self.path, "manifest.json")
        if not os.path.exists(p):
            return None
        try:
            with open(p) as f:
                return json.load(f)
        except (OSError, ValueError):
            return None  # unreadable manifest: the stage is redone

    def file(self, name: str) -> str:
        return os.path.join(self.path, name)

    def save(self) -> bool:
        """Write the manifest if it changed; True when written."""
        data = (json.dumps(self.manifest, indent=1, sort_keys=True) + "\n").encode()
        return write_if_changed(self.file("manifest.json"), data)

    @property
    def complete(self) -> bool:
        return bool(self.manifest.get("complete")) and all(
            os.path.exists(self.file(n)) for n in self.manifest.get("files", {}))

    def verify(self) -> bool:
        """True when every file listed under ``files`` exists and matches its sha256."""
        for name, digest in self.manifest.get("files", {}).items():
            p = self.file(name)
            if not os.path.exists(p) or sha256_file(p) != digest:
                return False
        return True

    def set_complete(self, files: dict) -> None:
        self.manifest["files"] = dict(files)
        self.manifest["complete"] = True
        self.save()

    def frame_entry(self, frame: int):
        """``{"files": {name: sha256}, "src": str}`` of ``frame`` or None."""
        return self.manifest["frames"].get(str(frame))

    def frame_done(self, frame: int, src: str | None = None, verify: bool = False) -> bool:
        """True when the manifest lists ``frame``, its files exist (and match their checksums with
        ``verify``) and, when ``src`` is given, it was made from that upstream content."""
        e = self.frame_entry(frame)
        if not e or (src is not None and e.get("src") != src):
            return False
        sizes = e.get("sizes", {})
        for name, digest in e["files"].items():
            p = self.file(name)
            try:
                size = os.stat(p).st_size
            except FileNotFoundError:
                return False
            if name in sizes and size != sizes[name]:  # cheap truncation check on every bake
                return False
            if verify and sha256_file(p) != digest:
                return False
        return True

    def set_frame(self, frame: int, files: dict, src: str = "", save: bool = True) -> None:
        sizes = {n: os.stat(self.file(n)).st_size for n in files}
        self.manifest["frames"][str(frame)] = {"files": dict(files), "sizes": sizes, "src": src}
        if save:
            self.save()

    def drop_frames(self, frames) -> None:
        changed = False
        for f in frames:
            changed |= self.manifest["frames"].pop(str(f), None) is not None
        if changed:
            self.save()

    def reset(self) -> None:
        """Forget every output (``--force``): the stage is recomputed and its files overwritten."""
        self.manifest["frames"] = {}
        self.manifest["files"] = {}
        self.manifest["complete"] = False
        self.save()

    def frames_present(self) -> list:
        return sorted(int(f) for f in self.manifest["frames"] if self.frame_done(int(f)))


class CacheLock:
    """Exclusive ``flock`` on ``CACHE/.lock`` for the duration of a bake (released on exit or crash)."""

    def __init__(self, root: str):
        os.makedirs(root, exist_ok=True)
        self.path = os.path.join(root, ".lock")
        self.fd = None

    def __enter__(self):
        self.fd = os.open(self.path, os.O_CREAT | os.O_RDWR, 0o644)
        try:
            fcntl.flock(self.fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(self.fd)
            raise CacheLocked(f"{self.path}: another bake is using this cache folder; wait for it or use "
                              "another --cache") from None
        return self

    def __exit__(self, *exc):
        fcntl.flock(self.fd, fcntl.LOCK_UN)
        os.close(self.fd)
