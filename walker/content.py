"""What a dataset holds, apart from how its files store it: content digests, the record of what made it, and
the field-by-field comparison of two datasets (``mcloc-gen diff``).

The file fingerprint (:func:`walker.checks.dataset_fingerprint`) hashes the shards' bytes: it guards against
corruption, and changes with an HDF5, h5py or zlib of another version even when every pixel is equal. The
content fingerprint hashes the decoded arrays of every shard (images, poses, labels, seeds, rejection counts)
and the recorded config: two datasets with the same content fingerprint hold the same data, whatever made their
files. The manifest records both, per shard and for the dataset.
"""

from __future__ import annotations

import hashlib
import json
import platform
from dataclasses import dataclass, field
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from mcloc.errors import McLocError
from mcloc.precision import cpu_model

from .shards import ShardError, load_manifest, open_shard

PACKAGES = ("mcloc", "numpy", "h5py", "pillow", "PyOpenGL", "pyrender2")


def _array_bytes(a: np.ndarray) -> tuple[str, bytes]:
    """A canonical (type, bytes) of an array: strings as UTF-8 joined by NUL, numbers little-endian."""
    if a.dtype.kind in "OSU":
        items = [x.decode() if isinstance(x, bytes) else str(x) for x in np.asarray(a, dtype=object).ravel()]
        return "str", "\0".join(items).encode()
    a = np.ascontiguousarray(a)
    le = a.astype(a.dtype.newbyteorder("<"), copy=False)
    return le.dtype.str, le.tobytes()


def field_digest(a: np.ndarray) -> str:
    """sha256 of an array's type, shape and values."""
    kind, data = _array_bytes(a)
    h = hashlib.sha256(f"{kind}:{list(a.shape)}:".encode())
    h.update(data)
    return h.hexdigest()


def shard_content(path: Path) -> dict[str, Any]:
    """Each field's digest of the shard at ``path`` (images decoded, scene by scene) and their combined sha256."""
    fields: dict[str, str] = {}
    with open_shard(path) as h:
        for name in sorted(h):
            ds = h[name]
            if name == "images":
                d = hashlib.sha256(f"|u1:{list(ds.shape)}:".encode())
                for j in range(ds.shape[0]):
                    d.update(np.ascontiguousarray(ds[j]).tobytes())
                fields[name] = d.hexdigest()
            else:
                fields[name] = field_digest(ds[()])
    return {"sha256": hashlib.sha256(json.dumps(fields, sort_keys=True).encode()).hexdigest(), "fields": fields}


def made_by(gl: dict[str, str] | None) -> dict[str, Any]:
    """What made a dataset: the versions of mcloc, Python and the libraries that write or render it (h5py with
    its HDF5), the GL strings of the renderer the workers used, and the CPU."""
    out: dict[str, Any] = {"python": platform.python_version()}
    for pkg in PACKAGES:
        try:
            out[pkg] = version(pkg)
        except PackageNotFoundError:
            out[pkg] = "absent"
    out["hdf5"] = h5py.version.hdf5_version
    out["gl"] = gl or {}
    out["cpu"] = cpu_model()
    return out


# --- the comparison -----------------------------------------------------------------------------------------


@dataclass
class Diff:
    """How two datasets differ: equal content (``first`` is None), and whether their shard files are equal too."""

    same_files: bool
    first: str | None = None                      # "train scene 3, field poses", or what differs in structure
    images: dict[str, Any] = field(default_factory=dict)   # differing pixels and the largest difference, if any
    poses_equal: bool = True
    scenes_compared: int = 0

    @property
    def equal(self) -> bool:
        return self.first is None

    def report(self) -> str:
        if self.equal:
            files = "and the same files" if self.same_files else "in files that differ (the containers alone differ)"
            return f"same content: {self.scenes_compared} scenes, every field equal, {files}"
        lines = [f"content differs: first at {self.first}"]
        if self.images:
            lines.append(f"images: {self.images['pixels']} pixel values differ in the first differing scene, the "
                         f"largest by {self.images['max']}")
        lines.append("poses: exactly equal" if self.poses_equal else "poses: differ")
        return "\n".join(lines)


def _scenes(man: dict[str, Any]) -> list[tuple[str, str, int]]:
    """(split, shard file, row) of every scene, in the order of the dataset's scene index."""
    out = []
    for s in man["shards"]:
        a, b = s["scenes"]
        out += [(s["split"], s["file"], r) for r in range(b - a)]
    return out


def diff(a: Path | str, b: Path | str) -> Diff:
    """Compare datasets ``a`` and ``b`` scene by scene and field by field on the decoded arrays."""
    a, b = Path(a), Path(b)
    ma, mb = load_manifest(a), load_manifest(b)
    same_files = [s["sha256"] for s in ma["shards"]] == [s["sha256"] for s in mb["shards"]]
    out = Diff(same_files=same_files)
    if ma["config"] != mb["config"]:
        keys = sorted(k for k in set(ma["config"]) | set(mb["config"]) if ma["config"].get(k) != mb["config"].get(k))
        out.first = f"the config ({', '.join(keys)})"
        return out
    sa, sb = _scenes(ma), _scenes(mb)
    if len(sa) != len(sb):
        out.first = f"the scene count ({len(sa)} against {len(sb)})"
        return out
    files: dict[tuple[Path, str], h5py.File] = {}

    def shard(root: Path, name: str) -> h5py.File:
        if (root, name) not in files:
            files[(root, name)] = open_shard(root / name)
        return files[(root, name)]

    try:
        n_train = sum(1 for s in sa if s[0] == "train")
        for i, ((split, fa, ra), (_, fb, rb)) in enumerate(zip(sa, sb, strict=True)):
            ha, hb = shard(a, fa), shard(b, fb)
            where = f"{split} scene {i if split == 'train' else i - n_train}"
            names = sorted(set(ha) | set(hb))
            for name in names:
                if name not in ha or name not in hb:
                    out.first = f"{where}, field {name} (only in {'one' if name in ha else 'the other'} dataset)"
                    break
                va, vb = ha[name][ra], hb[name][rb]
                if field_digest(np.asarray(va)) == field_digest(np.asarray(vb)):
                    continue
                out.first = f"{where}, field {name}"
                if name == "images":
                    d = np.abs(va.astype(np.int16) - vb.astype(np.int16))
                    out.images = {"pixels": int(np.count_nonzero(d)), "max": int(d.max())}
                break
            out.scenes_compared = i + 1
            if out.first is not None:
                break
        # equal content already compared every scene's poses; otherwise the scenes after the first difference
        # were not, and the report says whether the poses differ anywhere
        out.poses_equal = out.first is None or all(
            np.array_equal(shard(a, fa)[k][ra], shard(b, fb)[k][rb])
            for (_, fa, ra), (_, fb, rb) in zip(sa, sb, strict=True) for k in ("poses", "poses_raw"))
    except (OSError, KeyError, ShardError) as e:
        raise McLocError(f"cannot compare {a} and {b}: {e}") from None
    finally:
        for h in files.values():
            h.close()
    return out
