"""A fixed-shape replay buffer in JAX: a ring of `capacity` items of any pytree.

    buffer = init(example_item, capacity)
    buffer = add(buffer, items, valid)          # items: a leading axis of n; valid (n,) bool
    batch = sample(buffer, key, batch_size)     # uniform over the entries written so far

Everything is jit/scan-able (no data-dependent shapes): `add` writes the valid items of a batch
in order at the next free slots (modulo capacity; of more than `capacity` valid items only the
last `capacity` are kept) and drops the others; `sample` draws indices uniformly from
[0, size), so only written entries are ever returned once one exists (with size 0 it returns
slot 0, zeros). The oldest entries are overwritten first.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
from flax import struct


@struct.dataclass
class Buffer:
    """data: the pytree with a leading capacity axis; position () int32 the next slot to write;
    size () int32 entries written (at most capacity)."""

    data: Any
    position: jax.Array
    size: jax.Array

    @property
    def capacity(self) -> int:
        return jax.tree.leaves(self.data)[0].shape[0]


def init(example: Any, capacity: int) -> Buffer:
    """An empty buffer for items shaped like `example` (one item, no leading axis)."""
    if capacity < 1:
        raise ValueError(f"capacity must be >= 1, got {capacity}")
    data = jax.tree.map(lambda x: jnp.zeros((capacity,) + jnp.shape(x), jnp.asarray(x).dtype),
                        example)
    return Buffer(data=data, position=jnp.zeros((), jnp.int32), size=jnp.zeros((), jnp.int32))


def add(buffer: Buffer, items: Any, valid: jax.Array | None = None) -> Buffer:
    """The buffer with the valid items (leading axis n) appended in order."""
    n = jax.tree.leaves(items)[0].shape[0]
    cap = buffer.capacity
    valid = jnp.ones((n,), bool) if valid is None else jnp.asarray(valid, bool)
    rank = jnp.cumsum(valid.astype(jnp.int32)) - 1  # order among the valid items
    count = jnp.sum(valid.astype(jnp.int32))
    keep = valid & (rank >= count - cap)  # only the last `cap` of them fit
    slot = jnp.where(keep, (buffer.position + rank) % cap, cap)  # cap: out of range, dropped
    data = jax.tree.map(lambda d, x: d.at[slot].set(x.astype(d.dtype), mode="drop"),
                        buffer.data, items)
    return Buffer(data=data, position=((buffer.position + count) % cap).astype(jnp.int32),
                  size=jnp.minimum(buffer.size + count, cap).astype(jnp.int32))


def sample(buffer: Buffer, key: jax.Array, batch_size: int) -> Any:
    """batch_size items drawn uniformly (with replacement) from the written entries."""
    index = jax.random.randint(key, (batch_size,), 0, jnp.maximum(buffer.size, 1))
    return jax.tree.map(lambda d: d[index], buffer.data)
