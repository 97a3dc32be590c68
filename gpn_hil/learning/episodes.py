"""The episode dataset: the QD repertoire's throws as executed in the emulator.

A dataset is a directory::

    manifest.json            format, version, seed, configuration, code version, counts,
                             archive statistics, and one entry per shard with its SHA-256
    elites.npz               the search's output, one row per episode to execute:
                             policies (N, 15), measures (N, 4), objective (N,)
    shards/episodes_KKKKK.npz
                             episodes [K·S, K·S + n) of `elites`, S = shard size:
                             index (n,)            row in elites.npz
                             landing (n, 2)        emulator landing point, m (NaN: none)
                             landed_on (n,)        'floor', 'obstacle/<name>' or 'nothing'
                             contacts (n,)         kinds of the contacts, ';'-joined
                             release_time (n,)     s; landing_time (n,) s (NaN: none)
                             arm_times (n, A)      s, A = 64 samples from start to rest
                             arm_positions (n, A, 7) rad, executed right-arm joint angles
                             ball_positions (n, B, 3) m, B = 32 waypoints equally spaced in
                                                   time from release to landing

Every file is written to a temporary name and renamed into place, and the manifest is rewritten
(atomically) after each shard, so a killed collection leaves only whole shards behind: it
resumes at the first missing shard, and nothing is lost or duplicated.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from gpn_hil.files import sha256_of, write_atomic, write_json

DATASET_FORMAT = "gpn-hil/episodes"
DATASET_VERSION = 1
ARM_SAMPLES = 64
BALL_WAYPOINTS = 32
EPISODE_FIELDS = (
    "index",
    "landing",
    "landed_on",
    "contacts",
    "release_time",
    "landing_time",
    "arm_times",
    "arm_positions",
    "ball_positions",
)


class DatasetError(RuntimeError):
    """A dataset that cannot be used as asked; the message names the file and what to do."""


def save_npz(path: Path, **arrays: np.ndarray) -> str:
    """Atomically write a compressed npz; returns its SHA-256."""
    # Typed as Any: numpy's stub would match a key named allow_pickle against its bool flag.
    named: dict[str, Any] = arrays
    write_atomic(path, lambda handle: np.savez_compressed(handle, **named))
    return sha256_of(path)


@dataclass(frozen=True)
class Episodes:
    """All episodes of a dataset, N rows each (see the module docstring for the fields)."""

    policies: np.ndarray
    measures: np.ndarray
    objective: np.ndarray
    landing: np.ndarray
    landed_on: np.ndarray
    contacts: np.ndarray
    release_time: np.ndarray
    landing_time: np.ndarray
    arm_times: np.ndarray
    arm_positions: np.ndarray
    ball_positions: np.ndarray

    def __len__(self) -> int:
        return len(self.policies)


class EpisodeStore:
    """Reads and writes one dataset directory.

    Args:
        root: the dataset directory.
    """

    def __init__(self, root: str | Path) -> None:
        self.root = Path(root)
        self.manifest_path = self.root / "manifest.json"

    def exists(self) -> bool:
        """Whether a manifest is there."""
        return self.manifest_path.exists()

    def manifest(self) -> dict:
        """The parsed manifest; `DatasetError` if missing, malformed or of another version."""
        try:
            manifest = json.loads(self.manifest_path.read_text())
        except FileNotFoundError as exc:
            raise DatasetError(
                f"{self.manifest_path} does not exist; make a dataset with: gpn-hil collect "
                f"--out {self.root}"
            ) from exc
        except json.JSONDecodeError as exc:
            raise DatasetError(f"{self.manifest_path}: malformed JSON: {exc}") from exc
        if manifest.get("format") != DATASET_FORMAT or manifest.get("version") != DATASET_VERSION:
            raise DatasetError(
                f"{self.manifest_path}: expected {DATASET_FORMAT} version {DATASET_VERSION}, got "
                f"{manifest.get('format')!r} version {manifest.get('version')!r}"
            )
        return manifest

    def write_manifest(self, manifest: dict) -> None:
        """Atomically replace the manifest."""
        write_json(self.manifest_path, manifest, sort_keys=True)

    def create(self, elites: dict[str, np.ndarray], manifest: dict) -> dict:
        """Start a dataset from the search's elites; returns the manifest written."""
        digest = save_npz(
            self.root / "elites.npz",
            policies=elites["policies"],
            measures=elites["measures"],
            objective=elites["objective"],
        )
        manifest = {
            **manifest,
            "format": DATASET_FORMAT,
            "version": DATASET_VERSION,
            "elites": {"file": "elites.npz", "sha256": digest, "count": len(elites["policies"])},
            "shards": {},
        }
        self.write_manifest(manifest)
        return manifest

    def elites(self) -> dict[str, np.ndarray]:
        """The search output, checked against the manifest's checksum."""
        entry = self.manifest()["elites"]
        path = self.root / entry["file"]
        self._verify(path, entry["sha256"])
        with np.load(path) as data:
            return {key: data[key] for key in data.files}

    def _verify(self, path: Path, digest: str) -> None:
        if not path.exists():
            raise DatasetError(f"{path} is missing; rerun the same gpn-hil collect to redo it")
        if sha256_of(path) != digest:
            raise DatasetError(
                f"{path} does not match its checksum in {self.manifest_path}; delete it and "
                "rerun the same gpn-hil collect to redo it"
            )

    def shard_path(self, shard: int) -> Path:
        """Where shard `shard` lives."""
        return self.root / "shards" / f"episodes_{shard:05d}.npz"

    def missing_shards(self, shard_size: int) -> list[int]:
        """Shards not yet written (or whose file disappeared), in order."""
        manifest = self.manifest()
        count = manifest["elites"]["count"]
        shards = (count + shard_size - 1) // shard_size
        done = manifest["shards"]
        return [k for k in range(shards) if str(k) not in done or not self.shard_path(k).exists()]

    def write_shard(self, shard: int, episodes: dict[str, np.ndarray]) -> None:
        """Atomically write one shard, then record it in the manifest."""
        missing = set(EPISODE_FIELDS) - set(episodes)
        if missing:
            raise ValueError(f"shard {shard} lacks fields {sorted(missing)}")
        path = self.shard_path(shard)
        digest = save_npz(path, **episodes)
        manifest = self.manifest()
        manifest["shards"][str(shard)] = {
            "file": str(path.relative_to(self.root)),
            "first": int(episodes["index"][0]),
            "count": len(episodes["index"]),
            "sha256": digest,
        }
        manifest["counts"]["episodes"] = sum(s["count"] for s in manifest["shards"].values())
        self.write_manifest(manifest)

    def load(self) -> Episodes:
        """Every episode, checksums verified, ordered by index.

        Raises:
            DatasetError: a file is missing or corrupt, or the collection is not finished.
        """
        manifest = self.manifest()
        elites = self.elites()
        parts: dict[str, list[np.ndarray]] = {name: [] for name in EPISODE_FIELDS}
        for key in sorted(manifest["shards"], key=int):
            entry = manifest["shards"][key]
            path = self.root / entry["file"]
            self._verify(path, entry["sha256"])
            with np.load(path) as data:
                for name in EPISODE_FIELDS:
                    parts[name].append(data[name])
        if not parts["index"]:
            raise DatasetError(f"{self.root} holds no executed episodes yet; run gpn-hil collect")
        arrays = {name: np.concatenate(values) for name, values in parts.items()}
        index = arrays.pop("index")
        if len(np.unique(index)) != len(index):
            raise DatasetError(f"{self.root}: duplicated episodes in the shards")
        if len(index) != manifest["elites"]["count"]:
            raise DatasetError(
                f"{self.root}: {len(index)} of {manifest['elites']['count']} episodes executed; "
                "rerun the same gpn-hil collect to finish it"
            )
        order = np.argsort(index)
        return Episodes(
            policies=elites["policies"][index[order]],
            measures=elites["measures"][index[order]],
            objective=elites["objective"][index[order]],
            **{name: values[order] for name, values in arrays.items()},
        )
