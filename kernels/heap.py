"""An implicit 4-ary min-heap of (score, packed) entries as ``ti.func`` pieces, for the search kernels.

A heap lives in two flat arrays from offset ``base``: ``keys`` (float64 scores) and ``packs``
(int64 ``push order << 32 | vertex``). Entries compare by (score, packed); since push orders are
unique, ties in score pop the earliest push and the pop sequence does not depend on the arity.
The caller keeps the size and checks capacity before a push.
"""

import taichi as ti

ARITY = 4
VERTEX_MASK = 0xFFFFFFFF


@ti.func
def heap_push(
    keys: ti.template(), packs: ti.template(), base: ti.i64, size: ti.i64, key: ti.f64, packed: ti.i64
) -> ti.i64:
    """Insert (key, packed) into the heap of ``size`` entries at ``base``; return the new size."""
    j = size
    while j > 0:
        p = (j - 1) // ARITY
        pk = keys[base + p]
        if key < pk or (key == pk and packed < packs[base + p]):
            keys[base + j], packs[base + j] = pk, packs[base + p]
            j = p
        else:
            break
    keys[base + j], packs[base + j] = key, packed
    return size + 1


@ti.func
def heap_pop(keys: ti.template(), packs: ti.template(), base: ti.i64, size: ti.i64) -> ti.i64:
    """Remove the root of the heap of ``size`` (> 0) entries at ``base``; return the new size.

    Read the root (``keys[base]``, ``packs[base]``) before the call.
    """
    n = size - 1
    if n > 0:
        k_key, k_pk = keys[base + n], packs[base + n]
        i = ti.i64(0)
        while True:
            first = ARITY * i + 1
            if first >= n:
                break
            best = first
            bk, bp = keys[base + first], packs[base + first]
            for t in ti.static(range(1, ARITY)):
                ch = first + t
                if ch < n:
                    ck, cp = keys[base + ch], packs[base + ch]
                    if ck < bk or (ck == bk and cp < bp):
                        best, bk, bp = ch, ck, cp
            if bk < k_key or (bk == k_key and bp < k_pk):
                keys[base + i], packs[base + i] = bk, bp
                i = best
            else:
                break
        keys[base + i], packs[base + i] = k_key, k_pk
    return n
