"""Procedural meshes (trimesh) and their convex decomposition (coacd), cached on disk.

PhysX collides a dynamic body only through convex shapes (a triangle-mesh shape on a dynamic body falls
through the ground), so a non-convex part, like the U-shaped jaw of an open-end wrench, is split into convex
pieces once with coacd and the pieces are cached. The cache entry is keyed by a hash of the geometry's
parameters and the decomposition's parameters, so changing either builds a new entry and never reuses a
stale one. We call coacd ourselves instead of ManiSkill's builder option, which caches beside the source
mesh (possibly inside a read-only installed package) and runs coacd in a spawned process that re-imports the
caller's ``__main__``.

Cache folder: ``cache_dir`` where a function takes it, else ``$FIXTURE_BENCH_CACHE``, else
``~/.cache/fixture_bench``; meshes go to its ``meshes/`` subfolder. Entries are written to a temporary folder
and renamed into place, so a crash or a concurrent build never leaves a half-written entry behind.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import shutil
import tempfile
from dataclasses import asdict, dataclass
from pathlib import Path

import coacd
import numpy as np
import shapely.geometry
import trimesh

CACHE_ENV_VAR = "FIXTURE_BENCH_CACHE"
DEFAULT_CACHE_DIR = Path("~/.cache/fixture_bench")
_FORMAT = 1
"""Bumped when the layout of a cache entry changes (old entries are then ignored, not misread)."""


def cache_root(cache_dir: str | os.PathLike | None = None) -> Path:
    """The cache folder: ``cache_dir`` if given, else ``$FIXTURE_BENCH_CACHE``, else ``~/.cache/fixture_bench``."""
    if cache_dir is None:
        cache_dir = os.environ.get(CACHE_ENV_VAR) or DEFAULT_CACHE_DIR
    return Path(cache_dir).expanduser()


@dataclass(frozen=True)
class OpenJawGeometry:
    """The jaw of an open-end wrench: a flat plate with a rectangular slot open toward local +x, extruded
    along local z. The local origin is the centre of the nut the slot holds, at mid-thickness; the handle
    attaches to the jaw's back face at local ``x = back_x_m``."""

    slot_width_m: float
    """Width of the slot (the distance between its two parallel faces, which grip two flats of the nut)."""
    slot_back_m: float
    """Distance from the nut's centre back (local -x) to the slot's bottom face."""
    slot_front_m: float
    """Distance from the nut's centre forward (local +x) to the jaw's open end (the slot's mouth)."""
    arm_width_m: float
    """Width of each of the two arms beside the slot."""
    back_thickness_m: float
    """Material behind the slot's bottom, along local -x."""
    thickness_m: float
    """Plate thickness along local z."""

    def __post_init__(self):
        for k, v in asdict(self).items():
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"OpenJawGeometry.{k} must be a positive finite number (metres), got {v!r}")

    @property
    def back_x_m(self) -> float:
        """Local x of the jaw's back face (where the handle starts)."""
        return -(self.slot_back_m + self.back_thickness_m)

    @property
    def outer_half_width_m(self) -> float:
        return self.slot_width_m / 2 + self.arm_width_m

    def outline(self) -> shapely.geometry.Polygon:
        """The jaw's outline in the local xy plane (a U, counter-clockwise)."""
        hw, sw = self.outer_half_width_m, self.slot_width_m / 2
        xb, xs, xf = self.back_x_m, -self.slot_back_m, self.slot_front_m
        return shapely.geometry.Polygon([(xb, -hw), (xf, -hw), (xf, -sw), (xs, -sw), (xs, sw), (xf, sw), (xf, hw), (xb, hw)])

    def mesh(self) -> trimesh.Trimesh:
        """The jaw as a closed triangle mesh, centred on local z = 0."""
        m = trimesh.creation.extrude_polygon(self.outline(), height=self.thickness_m)
        m.apply_translation([0.0, 0.0, -self.thickness_m / 2])
        return m


@dataclass(frozen=True)
class HexPrismGeometry:
    """A hexagonal prism (a bolt's head) about local z, centred on the origin, two flats normal to local y."""

    across_flats_m: float
    """Distance between two opposite flats."""
    height_m: float
    """Height along local z."""

    def __post_init__(self):
        for k, v in asdict(self).items():
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"HexPrismGeometry.{k} must be a positive finite number (metres), got {v!r}")

    @property
    def circumradius_m(self) -> float:
        """Centre-to-corner distance."""
        return self.across_flats_m / math.sqrt(3.0)

    def mesh(self) -> trimesh.Trimesh:
        r = self.circumradius_m
        # corners at 0, 60, ... degrees: the flats between them face +-y (and +-60 degrees from it)
        ring = [(r * math.cos(k * math.pi / 3), r * math.sin(k * math.pi / 3)) for k in range(6)]
        m = trimesh.creation.extrude_polygon(shapely.geometry.Polygon(ring), height=self.height_m)
        m.apply_translation([0.0, 0.0, -self.height_m / 2])
        return m


def convex_mesh_file(geometry, cache_dir: str | os.PathLike | None = None) -> Path:
    """An ``.obj`` of a convex ``geometry.mesh()``, cached like the decompositions (PhysX cooks a convex shape
    from a file). Raises ``ValueError`` if the mesh is not convex."""
    root = cache_root(cache_dir) / "meshes"
    key = cache_key(geometry, None)
    path = root / f"{type(geometry).__name__.lower()}-{key}.obj"
    if path.is_file():
        return path
    mesh = geometry.mesh()
    if not mesh.is_convex:
        raise ValueError(f"{geometry!r} is not convex; use convex_decomposition()")
    root.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}-", suffix=".obj", dir=root)
    os.close(fd)
    try:
        mesh.export(tmp)
        os.replace(tmp, path)  # atomic; a concurrent writer wrote the same bytes
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


@dataclass(frozen=True)
class CoacdParams:
    """coacd settings that change its output (part of the cache key)."""

    threshold: float = 0.05
    """Concavity threshold (smaller: more, tighter parts). 0.05 splits the U into its three boxes."""
    seed: int = 0
    """coacd's random seed (its tree search is randomized): fixed, so one geometry gives one decomposition."""

    def __post_init__(self):
        if not (isinstance(self.threshold, (int, float)) and 0.01 <= self.threshold <= 1):
            raise ValueError(f"CoacdParams.threshold must be in [0.01, 1], got {self.threshold!r}")


@dataclass(frozen=True)
class ConvexParts:
    """A cached convex decomposition: one ``.obj`` per convex part, and the whole mesh for rendering."""

    part_files: tuple[Path, ...]
    """Convex parts, one file each (PhysX cooks each into one convex shape)."""
    visual_file: Path
    """The undecomposed mesh (for the visual shape)."""
    from_cache: bool
    """True when the entry already existed (coacd did not run)."""


def cache_key(geometry, params: CoacdParams | None) -> str:
    """Hash of everything that decides a cache entry's content (``params=None``: no decomposition)."""
    payload = json.dumps(
        {"format": _FORMAT, "kind": type(geometry).__name__, "geometry": asdict(geometry),
         "coacd": None if params is None else asdict(params), "coacd_version": None if params is None else _coacd_version()},
        sort_keys=True,
    )
    return hashlib.sha256(payload.encode()).hexdigest()[:20]


def _coacd_version() -> str:
    from importlib.metadata import version

    return version("coacd")


def convex_decomposition(geometry, params: CoacdParams = CoacdParams(), cache_dir: str | os.PathLike | None = None) -> ConvexParts:
    """The convex parts of ``geometry.mesh()``: read from the cache, or computed with coacd once and cached.

    Raises ``RuntimeError`` if coacd returns no part (a geometry it cannot decompose).
    """
    root = cache_root(cache_dir) / "meshes"
    key = cache_key(geometry, params)
    entry = root / f"{type(geometry).__name__.lower()}-{key}"
    manifest = entry / "manifest.json"
    if manifest.is_file():
        names = json.loads(manifest.read_text())["parts"]
        return ConvexParts(tuple(entry / n for n in names), entry / "visual.obj", from_cache=True)

    mesh = geometry.mesh()
    coacd.set_log_level("error")
    parts = coacd.run_coacd(coacd.Mesh(np.asarray(mesh.vertices), np.asarray(mesh.faces)), threshold=params.threshold,
                            seed=params.seed)
    if not parts:
        raise RuntimeError(f"coacd returned no convex part for {geometry!r}")
    root.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{entry.name}-", dir=root))
    try:
        names = []
        for i, (v, f) in enumerate(parts):
            name = f"part_{i:02d}.obj"
            trimesh.Trimesh(np.asarray(v), np.asarray(f), process=False).export(tmp / name)
            names.append(name)
        mesh.export(tmp / "visual.obj")
        (tmp / "manifest.json").write_text(json.dumps({"parts": names, "geometry": asdict(geometry), "coacd": asdict(params)}, indent=1))
        try:
            tmp.rename(entry)
        except OSError:
            # Another process built the same entry meanwhile: its parts are identical (same key, same seed).
            if not manifest.is_file():
                raise
            shutil.rmtree(tmp, ignore_errors=True)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return ConvexParts(tuple(entry / n for n in names), entry / "visual.obj", from_cache=False)
