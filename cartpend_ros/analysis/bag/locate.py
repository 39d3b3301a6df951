"""Where a bag's data is: its MCAP files, its ``metadata.yaml``, its name and custom data."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from cartpend_ros.core.errors import BagError


@dataclass
class BagFiles:
    """Where the bag's data is: its MCAP files, metadata.yaml and the name of the bag."""

    path: Path  # as given
    root: Path  # the bag: its directory, or a lone .mcap file
    files: list[Path]
    stem: str  # the bag's name
    metadata: dict[str, Any] = field(default_factory=dict)  # rosbag2_bagfile_information
    warnings: list[str] = field(default_factory=list)


def locate_bag(path: str | Path) -> BagFiles:
    """The MCAP files of a bag directory (per its metadata.yaml, else every ``*.mcap``), or
    the ``.mcap`` file given itself.

    Raises
    ------
    BagError
        The path does not exist, or holds no ``.mcap`` file.
    """
    import yaml

    p = Path(path)
    if not p.exists():
        msg = f'bag {p} does not exist'
        raise BagError(msg)
    if p.is_file():
        try:
            meta = read_metadata(p.parent / 'metadata.yaml')
        except (yaml.YAMLError, OSError, UnicodeDecodeError):
            meta = {}
        listed = meta.get('relative_file_paths') or []
        if p.name in listed:  # one file of a rosbag2 bag: the bag's name is its directory's
            return BagFiles(p, p.parent, [p], p.parent.name, meta)
        return BagFiles(p, p, [p], p.stem)
    if not p.is_dir():
        msg = f'bag {p} is neither a directory nor a file'
        raise BagError(msg)
    warnings: list[str] = []
    meta = {}
    try:
        meta = read_metadata(p / 'metadata.yaml')
    except (yaml.YAMLError, OSError, UnicodeDecodeError) as exc:
        warnings.append(f'{p / "metadata.yaml"} is unreadable ({type(exc).__name__}); '
                        'reading the .mcap files without it')
    listed = [p / r for r in _relative_paths(meta, p)]
    files = [f for f in listed if f.is_file()]
    if listed and len(files) < len(listed):
        gone = ', '.join(str(f.name) for f in listed if not f.is_file())
        warnings.append(f'metadata.yaml lists file(s) that are missing: {gone}')
    if not files:
        files = sorted(f for f in p.glob('*.mcap') if f.is_file())
    if not files:
        what = 'an empty directory' if not any(p.iterdir()) else 'a directory without .mcap files'
        msg = f'bag {p}: {what}, not a rosbag2 bag in MCAP storage'
        raise BagError(msg)
    root = p if p.name else p.resolve()
    return BagFiles(p, root, files, root.name, meta, warnings)


def _relative_paths(meta: dict[str, Any], bag: Path) -> list[str]:
    """``relative_file_paths`` of the metadata; BagError for one that leaves the bag."""
    listed = meta.get('relative_file_paths') or []
    if not isinstance(listed, list):
        return []
    root = bag.resolve()
    out = []
    for r in listed:
        rel = str(r)
        inside = (bag / rel).resolve()
        if Path(rel).is_absolute() or '..' in Path(rel).parts or not inside.is_relative_to(root):
            msg = (f'bag {bag}: metadata.yaml lists {rel!r}, a path outside the bag directory '
                   '(refused: every relative_file_paths entry must stay inside it)')
            raise BagError(msg)
        out.append(rel)
    return out


def read_metadata(path: Path) -> dict[str, Any]:
    """The ``rosbag2_bagfile_information`` of a ``metadata.yaml``; {} if there is none.

    Raises
    ------
    BagError
        The file is larger than ``CARTPEND_MAX_METADATA_BYTES`` or holds an alias (refused
        before it is parsed: a billion-laughs file expands to gigabytes).
    yaml.YAMLError, OSError, UnicodeDecodeError
        The file exists but cannot be read.
    """
    from cartpend_ros.experiment.limits import METADATA_BYTES, read_limited

    if not path.is_file():
        return {}
    text = read_limited(path, METADATA_BYTES, 'metadata.yaml', BagError).decode('utf-8')
    meta = safe_yaml(text, str(path))
    info = meta.get('rosbag2_bagfile_information') if isinstance(meta, dict) else None
    return info if isinstance(info, dict) else {}


def safe_yaml(text: str, what: str) -> Any:
    """``yaml.safe_load`` of rosbag2 metadata, after its size is bounded and its aliases
    refused (rosbag2 writes none; expanding them is how a 671-byte file becomes gigabytes).

    Raises
    ------
    BagError
        Larger than ``CARTPEND_MAX_METADATA_BYTES``, or an alias.
    yaml.YAMLError
        Not valid YAML.
    """
    import yaml

    from cartpend_ros.experiment.limits import METADATA_BYTES

    size = len(text.encode('utf-8', 'surrogatepass'))
    if size > METADATA_BYTES.value:
        raise BagError(f'{what}: {METADATA_BYTES.exceeded("the rosbag2 metadata", size)}')
    for ev in yaml.parse(text, Loader=yaml.CSafeLoader if yaml.__with_libyaml__
                         else yaml.SafeLoader):
        if isinstance(ev, yaml.AliasEvent):
            msg = (f'{what}: YAML alias *{ev.anchor} refused in the rosbag2 metadata '
                   '(aliases can expand without bound)')
            raise BagError(msg)
    return yaml.safe_load(text)


def custom_data(meta: Any) -> dict[str, str]:
    """The ``custom_data`` of rosbag2 metadata (with or without its top-level key), as str."""
    info = meta.get('rosbag2_bagfile_information', meta) if isinstance(meta, dict) else {}
    custom = info.get('custom_data') if isinstance(info, dict) else None
    return {str(k): str(v) for k, v in custom.items()} if isinstance(custom, dict) else {}
