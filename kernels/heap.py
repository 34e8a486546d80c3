"""An implicit min-heap of ``ARITY`` children a node, of (score, packed) entries as ``ti.func`` pieces,
for the search kernels.

A heap lives in the int64 work array from offset ``base``, entry ``j`` at ``base + 2 j``: the
float64 score's bits, then ``packed = push order << 32 | vertex``. A node's children are adjacent.
Entries compare by (score, packed), scores as floats; since push orders are unique, ties in score
pop the earliest push and the pop sequence does not depend on the arity.
The caller keeps the size and checks capacity before a push.
"""

import taichi as ti

ARITY = 2  # binary (4 read slower with the branchless pop); the pop order does not depend on it
VERTEX_MASK = 0xFFFFFFFF


@ti.func
def heap_top(work: ti.template(), base: ti.i64) -> ti.i32:
    """The vertex of the root entry."""
    return ti.cast(work[base + 1] & ti.i64(VERTEX_MASK), ti.i32)


@ti.func
def less(ka: ti.f64, pa: ti.i64, kb: ti.f64, pb: ti.i64) -> ti.i32:
    """1 iff entry (ka, pa) comes before (kb, pb), with no branch: by score, then by packed."""
    return ti.cast(ka < kb, ti.i32) | (ti.cast(ka == kb, ti.i32) & ti.cast(pa < pb, ti.i32))


@ti.func
def heap_push(work: ti.template(), base: ti.i64, size: ti.i64, key: ti.f64, packed: ti.i64) -> ti.i64:
    """Insert (key, packed) into the heap of ``size`` entries at ``base``; return the new size."""
    j = size
    while j > 0:
        p = (j - 1) // ARITY
        pk = ti.bit_cast(work[base + 2 * p], ti.f64)
        pp = work[base + 2 * p + 1]
        if less(key, packed, pk, pp) == 1:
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

    Bottom-up (Floyd): the hole at the root moves down along the lesser children to a leaf, with
    the choice of child taken without a branch (which child is lesser cannot be predicted), and
    the last entry then moves up from there. That costs one comparison a level on the way down,
    where sifting the last entry down costs two, and the last entry, being large, rarely moves up
    far.
    """
    n = size - 1
    if n > 0:
        k_bits, k_pk = work[base + 2 * n], work[base + 2 * n + 1]
        k_key = ti.bit_cast(k_bits, ti.f64)
        i = ti.i64(0)
        while ARITY * i + 1 < n:  # down: the hole at i takes its lesser child
            a = ARITY * i + 1
            best, bk, bp = a, ti.bit_cast(work[base + 2 * a], ti.f64), work[base + 2 * a + 1]
            for t in ti.static(range(1, ARITY)):
                ch = ti.min(a + t, n - 1)  # past the end: the child itself again, never lesser
                ck, cp = ti.bit_cast(work[base + 2 * ch], ti.f64), work[base + 2 * ch + 1]
                take = less(ck, cp, bk, bp)
                best = ti.select(take, ch, best)
                bk = ti.select(take, ck, bk)
                bp = ti.select(take, cp, bp)
            work[base + 2 * i], work[base + 2 * i + 1] = ti.bit_cast(bk, ti.i64), bp
            i = best
        while i > 0:  # up: the last entry from the leaf hole
            p = (i - 1) // ARITY
            pk, pp = ti.bit_cast(work[base + 2 * p], ti.f64), work[base + 2 * p + 1]
            if less(k_key, k_pk, pk, pp) == 0:
                break
            work[base + 2 * i], work[base + 2 * i + 1] = work[base + 2 * p], pp
            i = p
        work[base + 2 * i], work[base + 2 * i + 1] = k_bits, k_pk
    return n
