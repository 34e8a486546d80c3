"""An implicit min-heap of ``ARITY`` children a node, of (score, packed) entries as ``ti.func`` pieces,
for the search kernels.

A heap lives in the int64 work array from offset ``base``, entry ``j`` at ``base + 2 j``: the
float64 score's bits, then ``packed = push order << 32 | vertex``. A node's children are adjacent.
Entries compare by (score, packed), scores as floats; since push orders are unique, ties in score
pop the earliest push and the pop sequence does not depend on the arity.
The caller keeps the size and checks capacity before a push.
"""

import taichi as ti

ARITY = 2  # binary; the pop order does not depend on it
VERTEX_MASK = 0xFFFFFFFF


@ti.func
def heap_top(work: ti.template(), base: ti.i64) -> ti.i32:
    """The vertex of the root entry."""
    return ti.cast(work[base + 1] & ti.i64(VERTEX_MASK), ti.i32)


@ti.func
def heap_push(work: ti.template(), base: ti.i64, size: ti.i64, key: ti.f64, packed: ti.i64) -> ti.i64:
    """Insert (key, packed) into the heap of ``size`` entries at ``base``; return the new size."""
    j = size
    while j > 0:
        p = (j - 1) // ARITY
        pk = ti.bit_cast(work[base + 2 * p], ti.f64)
        pp = work[base + 2 * p + 1]
        if key < pk or (key == pk and packed < pp):
            work[base + 2 * j], work[base + 2 * j + 1] = work[base + 2 * p], pp
            j = p
        else:
            break
    work[base + 2 * j], work[base + 2 * j + 1] = ti.bit_cast(key, ti.i64), packed
    return size + 1


@ti.func
def heap_pop(work: ti.template(), base: ti.i64, size: ti.i64) -> ti.i64:
    """Remove the root of the heap of ``size`` (> 0) entries at ``base``; return the new size.

    Read the root (``work[base]``, ``work[base + 1]``) before the call.
    """
    n = size - 1
    if n > 0:
        k_bits, k_pk = work[base + 2 * n], work[base + 2 * n + 1]
        k_key = ti.bit_cast(k_bits, ti.f64)
        i = ti.i64(0)
        while True:
            first = ARITY * i + 1
            if first >= n:
                break
            best = first
            bk, bp = ti.bit_cast(work[base + 2 * first], ti.f64), work[base + 2 * first + 1]
            for t in ti.static(range(1, ARITY)):
                ch = first + t
                if ch < n:
                    ck, cp = ti.bit_cast(work[base + 2 * ch], ti.f64), work[base + 2 * ch + 1]
                    if ck < bk or (ck == bk and cp < bp):
                        best, bk, bp = ch, ck, cp
            if bk < k_key or (bk == k_key and bp < k_pk):
                work[base + 2 * i], work[base + 2 * i + 1] = ti.bit_cast(bk, ti.i64), bp
                i = best
            else:
                break
        work[base + 2 * i], work[base + 2 * i + 1] = k_bits, k_pk
    return n
