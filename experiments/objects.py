"""Where objects come from: mesh files on the command line, or a TOML manifest such as assets/objects.toml."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from experiments.config import ConfigError, load_toml
from planning.mesh import SUPPORTED_SUFFIXES

PROJECT_ROOT = Path(__file__).resolve().parent.parent
BUNDLED_MANIFEST = PROJECT_ROOT / "assets" / "objects.toml"


@dataclass(frozen=True)
class ObjectSource:
    """A mesh to prepare: a unique name, its file, the factor from file units to metres, a category."""

    name: str
    path: Path
    scale: float = 1.0
    category: str = ""


def pybullet_data_path() -> Path:
    import pybullet_data
    return Path(pybullet_data.getDataPath())


def resolve_path(text: str, relative_to: Path) -> Path:
    """A manifest path: "pybullet_data:<rel>" inside pybullet's data, else relative to the manifest."""
    if text.startswith("pybullet_data:"):
        return pybullet_data_path() / text.split(":", 1)[1]
    p = Path(text)
    return p if p.is_absolute() else relative_to / p


def load_manifest(path: str | Path = BUNDLED_MANIFEST) -> list[ObjectSource]:
    """Objects listed in a manifest ([[object]] tables with name, path, scale, category)."""
    path = Path(path)
    data = load_toml(path)
    entries = data.get("object", [])
    if not entries:
        raise ConfigError(f"{path}: no [[object]] entries")
    sources = []
    for i, entry in enumerate(entries):
        unknown = set(entry) - {"name", "path", "scale", "category"}
        if unknown or "path" not in entry:
            raise ConfigError(f"{path}: object {i + 1} needs 'path' and allows name, scale, category "
                              f"(found {', '.join(sorted(entry))})")
        p = resolve_path(entry["path"], path.parent)
        sources.append(ObjectSource(entry.get("name", p.stem), p, float(entry.get("scale", 1.0)),
                                    entry.get("category", "")))
    return unique_names(sources)


def sources_from_paths(paths: list[str | Path], scale: float = 1.0) -> list[ObjectSource]:
    """One source per mesh file; a folder contributes every mesh file inside it (sorted)."""
    sources = []
    for raw in paths:
        p = Path(raw)
        if p.is_dir():
            files = sorted(f for f in p.rglob("*") if f.suffix.lower() in SUPPORTED_SUFFIXES)
            sources.extend(ObjectSource(f.stem, f, scale) for f in files)
        else:
            sources.append(ObjectSource(p.stem, p, scale))
    return unique_names(sources)


def unique_names(sources: list[ObjectSource]) -> list[ObjectSource]:
    """Rename repeated names to name-2, name-3, ... in the order given."""
    seen: dict[str, int] = {}
    out = []
    for s in sources:
        count = seen.get(s.name, 0) + 1
        seen[s.name] = count
        out.append(s if count == 1 else ObjectSource(f"{s.name}-{count}", s.path, s.scale, s.category))
    return out
