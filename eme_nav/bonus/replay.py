"""D_tau: a replay buffer over the last rollouts, for bonuses that learn from more than the latest one.

Algorithm 1 of the EME paper records every transition in a buffer D_tau that grows over the run
and draws the metric's and the reward models' minibatches from it. A rollout of T x N
transitions is stored as one chunk: its T*N observations, plus the few successors that are not
the next row (after the last step and at episode ends, the true final observation), and for
every transition the index of its successor among those frames. So ``s_{t+1}`` costs no second
copy of the observation, and a chunk is ~T*N frames instead of 2*T*N.

Frames are kept in float16 (RGB/255, depth fractions and one-hot planes all survive it to
about 5e-4), so 16 rollouts of 1,024 transitions at 64x64 RGB-D are about 0.55 GB. The oldest
chunk is dropped when the buffer is full (``capacity`` counts transitions).
"""

from __future__ import annotations

import torch

from eme_nav.rl.storage import Transitions

FIELDS = ("actions", "rewards", "logits", "terminated")


class RolloutReplay:
    """The last ``capacity // (T*N)`` rollouts (at least one), sampled uniformly over transitions."""

    def __init__(self, capacity: int, dtype: torch.dtype = torch.float16):
        if capacity < 1:
            raise ValueError(f"replay capacity must be >= 1 transition, got {capacity}")
        self.capacity = capacity
        self.dtype = dtype
        self.chunks: list[dict[str, torch.Tensor]] = []
        self.next_slot = 0  # the chunk the next rollout replaces once the buffer is full

    def __len__(self) -> int:
        return sum(len(c["successor"]) for c in self.chunks)

    def add(self, batch: Transitions, **extra: torch.Tensor) -> None:
        """Store a rollout (its observations, actions, rewards, the acting policy's logits,
        terminations) and ``extra`` per-transition values, flat ``(T*N, ...)``."""
        if batch.logits is None or batch.terminated is None:
            raise ValueError("RolloutReplay.add needs the rollout's logits and terminations (Transitions)")
        t, n = batch.shape
        own = batch.own_successors()  # (T, N): successor is next_x[t], not x[t + 1]
        rows = torch.arange(t * n, device=batch.x.device).view(t, n)
        successor = torch.empty_like(rows)
        successor[:-1] = rows[1:]
        successor[own] = t * n + torch.arange(int(own.sum()), device=rows.device)
        chunk = {
            "frames": torch.cat([batch.flat("x"), batch.next_x[own]]).to(self.dtype),
            "successor": successor.reshape(-1),
            **{k: batch.flat(k).clone() for k in FIELDS},
            **extra,
        }
        slots = max(1, self.capacity // batch.planned_transitions)  # a preempted (shorter) rollout takes a whole slot
        if len(self.chunks) < slots:
            self.chunks.append(chunk)
        else:
            self.chunks[self.next_slot] = chunk
            self.next_slot = (self.next_slot + 1) % slots
        self._index()

    def _index(self) -> None:
        """Every chunk's per-transition fields concatenated in chunk order, so that a sample gathers each
        with one operation rather than one per chunk (the frames stay in their chunks)."""
        stored = [k for k in self.chunks[0] if k != "frames"]
        self._flat = {k: torch.cat([c[k] for c in self.chunks]) for k in stored}

    def sample(self, size: int, generator: torch.Generator) -> dict[str, torch.Tensor]:
        """``size`` transitions drawn uniformly with replacement: ``x``, ``next_x`` (float32, the
        networks' layout) and the stored fields and extras, on the buffer's device (grouped by
        rollout, not in draw order)."""
        if not self.chunks:
            raise ValueError("the replay buffer is empty: add a rollout first")
        sizes = torch.tensor([len(c["successor"]) for c in self.chunks])
        flat = torch.randint(0, int(sizes.sum()), (size,), generator=generator)
        which = torch.bucketize(flat, sizes.cumsum(0), right=True)
        order = torch.sort(which, stable=True).indices  # grouped by rollout, in draw order within one
        flat, which = flat[order], which[order]
        starts = sizes.cumsum(0) - sizes
        device = self._flat["successor"].device
        rows = (flat - starts[which]).to(device)
        successors = self._flat["successor"][flat.to(device)]
        x, next_x = [], []
        counts = torch.bincount(which, minlength=len(self.chunks)).tolist()
        begin = 0
        for c, count in enumerate(counts):  # one gather per rollout drawn: its frames and its successors'
            if count:
                mine = slice(begin, begin + count)
                both = self.chunks[c]["frames"][torch.cat([rows[mine], successors[mine]])]
                x.append(both[:count])
                next_x.append(both[count:])
                begin += count
        out = {k: v[flat.to(device)] for k, v in self._flat.items() if k != "successor"}
        for k, frames in (("x", x), ("next_x", next_x)):
            out[k] = torch.cat(frames).float().contiguous(memory_format=torch.channels_last)
        return out

    def state_dict(self) -> dict:
        return {"capacity": self.capacity, "next_slot": self.next_slot, "chunks": [dict(c) for c in self.chunks]}

    def load_state_dict(self, state: dict, device: torch.device | None = None) -> None:
        self.capacity, self.next_slot = int(state["capacity"]), int(state["next_slot"])
        self.chunks = [{k: v.to(device) if device is not None else v for k, v in c.items()} for c in state["chunks"]]
        if self.chunks:
            self._index()
