"""Approximate top-k search with a FAISS HNSW graph (``IndexHNSWFlat``), with ids, upsert and removal.

FAISS cannot delete from an HNSW graph, so removal is by tombstone:
- every stored vector has an internal label (its position in the graph); ``_label_ids[label]`` is the caller's
  id, or -1 once the label is dead;
- searches pass FAISS a selector that skips dead labels, so they never surface and results still hold k live
  hits when k live vectors exist;
- an upsert of a known id tombstones the old label and adds the new vector under a fresh one;
- when dead labels exceed ``rebuild_fraction`` of the graph, the live vectors (read back from the graph's
  flat storage) are re-inserted into a fresh graph, which reclaims memory and restores search quality;
  ``compact()`` does the same on demand. A rebuild holds the write lock, so searches wait for it.
Distances are squared L2 recomputed from the stored vectors, so they are exact for the hits returned.
"""

from __future__ import annotations

import json
import sys
import threading
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import faiss
import numpy as np

from gspr.index.base import (
    INT_OBJECT_BYTES,
    PAD_DISTANCE,
    PAD_ID,
    ReadWriteLock,
    check_dim,
    check_ids,
    check_k,
    check_vectors,
    empty_result,
    load_npz,
    save_npz_atomic,
)


@dataclass(frozen=True)
class HNSWConfig:
    #: graph degree (links per node per layer); 16 is FAISS's and hnswlib's usual default.
    m: int = 16
    #: candidate list size while inserting; larger builds a better graph, slower.
    ef_construction: int = 80
    #: candidate list size while searching (raised to k when k is larger); trades latency for recall.
    #: 128 is the larger of the two settings bench/index_search.py measures; its recall@10 per index size is
    #: in bench/README.md ("Index backends"), generated from bench/results/index_search.json.
    ef_search: int = 128
    #: rebuild the graph once tombstones exceed this fraction of its nodes.
    rebuild_fraction: float = 0.25

    def __post_init__(self) -> None:
        for name in ("m", "ef_construction", "ef_search"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name}: expected a positive integer, got {getattr(self, name)}")
        if not 0.0 < self.rebuild_fraction <= 1.0:
            raise ValueError(f"rebuild_fraction: expected a value in (0, 1], got {self.rebuild_fraction}")


class HNSWIndex:
    """FAISS HNSW index keyed by caller ids; thread-safe (concurrent searches, exclusive mutations)."""

    kind = "hnsw"

    def __init__(self, dim: int = 256, config: HNSWConfig | None = None):
        self.dim = check_dim(dim)
        self.config = config or HNSWConfig()
        self._lock = ReadWriteLock()
        self._graph = self._new_graph()
        self._label_ids = np.empty(0, dtype=np.int64)
        self._label_of: dict[int, int] = {}
        self._num_dead = 0
        # (selector, the objects it points into): dropped by mutations, built by the first search after one
        self._selector: tuple | None = None
        self._selector_mutex = threading.Lock()  # concurrent searches may race to build it

    def _new_graph(self) -> faiss.IndexHNSWFlat:
        graph = faiss.IndexHNSWFlat(self.dim, self.config.m)
        graph.hnsw.efConstruction = self.config.ef_construction
        graph.hnsw.efSearch = self.config.ef_search
        return graph

    def __len__(self) -> int:
        return len(self._label_of)

    @property
    def num_tombstones(self) -> int:
        return self._num_dead

    def ids(self) -> np.ndarray:
        with self._lock.read():
            return self._label_ids[self._label_ids >= 0].copy()

    def memory_bytes(self) -> int:
        """Approximate resident size: stored vectors, graph links, id arrays and the id -> label dict."""
        with self._lock.read():
            hnsw = self._graph.hnsw
            graph = self._graph.ntotal * self.dim * 4 + hnsw.neighbors.size() * 4 + hnsw.levels.size() * 4
            graph += hnsw.offsets.size() * 8
            ids = self._label_ids.nbytes + sys.getsizeof(self._label_of) + INT_OBJECT_BYTES * 2 * len(self._label_of)
            return int(graph + ids)

    def set_ef_search(self, ef_search: int) -> None:
        """Change the search-time candidate list size (the recall / latency trade-off) without rebuilding."""
        with self._lock.write():
            self.config = replace(self.config, ef_search=ef_search)

    # -- mutation -------------------------------------------------------------------------------------------
    def add(self, ids: np.ndarray, vectors: np.ndarray) -> None:
        ids = check_ids(ids)
        vectors = check_vectors(vectors, self.dim, rows=ids.size)
        if ids.size == 0:
            return
        with self._lock.write():
            self._kill([self._label_of[i] for i in ids.tolist() if i in self._label_of])
            start = self._graph.ntotal
            self._graph.add(vectors)
            self._label_ids = np.concatenate([self._label_ids, ids])
            self._label_of.update(zip(ids.tolist(), range(start, start + ids.size)))
            self._maybe_rebuild()

    def remove(self, ids: np.ndarray) -> int:
        ids = check_ids(ids)
        with self._lock.write():
            labels = [self._label_of.pop(i) for i in ids.tolist() if i in self._label_of]
            self._kill(labels)
            self._maybe_rebuild()
        return len(labels)

    def compact(self) -> None:
        """Rebuild the graph from the live vectors now, dropping every tombstone. Like the automatic rebuild it
        holds the write lock for about the build time of the live set (minutes at 1M on two cores), so a
        service with a large index sets ``rebuild_fraction=1.0`` and calls this when searches can wait."""
        with self._lock.write():
            if self._num_dead:
                self._rebuild()

    def _kill(self, labels: list[int]) -> None:
        if not labels:
            return
        self._label_ids[np.asarray(labels, dtype=np.int64)] = PAD_ID
        self._num_dead += len(labels)
        self._selector = None

    def _maybe_rebuild(self) -> None:
        total = self._graph.ntotal
        if self._num_dead and self._num_dead > self.config.rebuild_fraction * total:
            self._rebuild()

    def _rebuild(self) -> None:
        live = np.flatnonzero(self._label_ids >= 0)
        vectors = self._graph.storage.reconstruct_n(0, self._graph.ntotal)[live]
        graph = self._new_graph()
        if live.size:
            graph.add(np.ascontiguousarray(vectors))
        self._graph = graph
        self._label_ids = self._label_ids[live]
        self._label_of = dict(zip(self._label_ids.tolist(), range(live.size)))
        self._num_dead = 0
        self._selector = None

    def _dead_selector(self) -> tuple | None:
        """(IDSelectorNot(batch of dead labels), batch) or None; callers hold the tuple while searching so the
        batch the selector points into stays alive."""
        if self._num_dead == 0:
            return None
        with self._selector_mutex:
            if self._selector is None:
                batch = faiss.IDSelectorBatch(np.flatnonzero(self._label_ids < 0).astype(np.int64))
                self._selector = (faiss.IDSelectorNot(batch), batch)
            return self._selector

    # -- search ---------------------------------------------------------------------------------------------
    def search(self, queries: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
        k = check_k(k)
        queries = check_vectors(queries, self.dim, name="queries")
        with self._lock.read():
            if len(self) == 0 or queries.shape[0] == 0:
                return empty_result(queries.shape[0], k)
            params = faiss.SearchParametersHNSW()
            params.efSearch = max(self.config.ef_search, k)
            selector = self._dead_selector()
            if selector is not None:
                params.sel = selector[0]
            dist, labels = self._graph.search(queries, k, params=params)
            hit = labels >= 0
            ids = np.where(hit, self._label_ids[np.where(hit, labels, 0)], PAD_ID)
            dist = np.where(hit, dist, PAD_DISTANCE).astype(np.float32)
            return ids.astype(np.int64), dist

    # -- persistence ----------------------------------------------------------------------------------------
    def save(self, path: str | Path) -> None:
        with self._lock.read():
            save_npz_atomic(
                path,
                {
                    "kind": np.array(self.kind),
                    "dim": np.array(self.dim),
                    "config": np.array(json.dumps(asdict(self.config))),
                    "label_ids": self._label_ids,
                    "graph": faiss.serialize_index(self._graph),
                },
            )

    @classmethod
    def load(cls, path: str | Path) -> "HNSWIndex":
        data = load_npz(path)
        if str(data.get("kind")) != cls.kind:
            raise ValueError(f"path: {path} holds a {data.get('kind')!s} index, not {cls.kind}")
        index = cls(int(data["dim"]), HNSWConfig(**json.loads(str(data["config"]))))
        index._graph = faiss.deserialize_index(data["graph"])
        index._graph.hnsw.efSearch = index.config.ef_search
        index._label_ids = data["label_ids"].astype(np.int64)
        live = np.flatnonzero(index._label_ids >= 0)
        index._label_of = dict(zip(index._label_ids[live].tolist(), live.tolist()))
        index._num_dead = int(index._label_ids.size - live.size)
        if index._graph.ntotal != index._label_ids.size or index._graph.d != index.dim:
            raise ValueError(f"path: {path} is inconsistent (graph holds {index._graph.ntotal} x {index._graph.d})")
        return index


__all__ = ["HNSWConfig", "HNSWIndex"]
