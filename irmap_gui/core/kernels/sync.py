"""Atomic operations on int64 array cells for compiled code running in two
threads at once (:mod:`.sides`): what numba itself offers only on GPUs.

Each is one LLVM instruction with C++11 semantics: :func:`load_acquire` sees
everything the thread that last did :func:`store_release` (or
:func:`fetch_add`) on the cell wrote before it; :func:`fetch_add` is a
sequentially consistent read-modify-write. :func:`spin_pause` is the x86
``pause`` hint of a spin-wait loop; :func:`futex_wait` and
:func:`futex_wake` (Linux x86-64) let a thread that has waited long enough
sleep until the cell changes, so a waiting thread does not take a core from
the thread it waits for when the machine has more runnable threads than
cores. :func:`thread_cpu_ns` reads the calling thread's CPU clock, so a
thread can tell its work from its waiting.
"""

from __future__ import annotations

from llvmlite import ir
from numba import types
from numba.core import cgutils
from numba.extending import intrinsic


def _cell_pointer(context, builder, aryty, ary, idx, idxty):
    arr = context.make_array(aryty)(context, builder, ary)
    idx = context.cast(builder, idx, idxty, types.intp)
    return cgutils.get_item_pointer(context, builder, aryty, arr, [idx], wraparound=False)


def _int64_cells(ary, idx):
    return (isinstance(ary, types.Array) and ary.dtype == types.int64 and ary.ndim == 1
            and isinstance(idx, types.Integer))


@intrinsic
def load_acquire(typingctx, ary, idx):
    """``ary[idx]`` (int64, 1-D), an atomic load with acquire order."""
    if not _int64_cells(ary, idx):
        return None

    def codegen(context, builder, signature, args):
        ptr = _cell_pointer(context, builder, signature.args[0], args[0], args[1], signature.args[1])
        return builder.load_atomic(ptr, "acquire", 8)

    return types.int64(ary, idx), codegen


@intrinsic
def store_release(typingctx, ary, idx, val):
    """``ary[idx] = val`` (int64, 1-D), an atomic store with release order."""
    if not _int64_cells(ary, idx) or not isinstance(val, types.Integer):
        return None

    def codegen(context, builder, signature, args):
        ptr = _cell_pointer(context, builder, signature.args[0], args[0], args[1], signature.args[1])
        v = context.cast(builder, args[2], signature.args[2], types.int64)
        builder.store_atomic(v, ptr, "release", 8)
        return context.get_dummy_value()

    return types.void(ary, idx, val), codegen


@intrinsic
def fetch_add(typingctx, ary, idx, val):
    """``old = ary[idx]; ary[idx] += val; return old`` (int64, 1-D), atomically."""
    if not _int64_cells(ary, idx) or not isinstance(val, types.Integer):
        return None

    def codegen(context, builder, signature, args):
        ptr = _cell_pointer(context, builder, signature.args[0], args[0], args[1], signature.args[1])
        v = context.cast(builder, args[2], signature.args[2], types.int64)
        return builder.atomic_rmw("add", ptr, v, "seq_cst")

    return types.int64(ary, idx, val), codegen


@intrinsic
def spin_pause(typingctx):
    """The ``pause`` instruction: a spin-wait loop's hint to the processor."""

    def codegen(context, builder, signature, args):
        fnty = ir.FunctionType(ir.VoidType(), [])
        builder.call(cgutils.get_or_insert_function(builder.module, fnty, "llvm.x86.sse2.pause"), [])
        return context.get_dummy_value()

    return types.void(), codegen


_SYS_FUTEX = 202  # x86-64
_FUTEX_WAIT_PRIVATE = 128
_FUTEX_WAKE_PRIVATE = 129


def _futex_call(context, builder, ptr, op, val, timeout_ptr):
    i64 = ir.IntType(64)
    fnty = ir.FunctionType(i64, [i64], var_arg=True)
    fn = cgutils.get_or_insert_function(builder.module, fnty, "syscall")
    addr = builder.ptrtoint(ptr, i64)
    zero = ir.Constant(i64, 0)
    return builder.call(fn, [ir.Constant(i64, _SYS_FUTEX), addr, ir.Constant(ir.IntType(32), op),
                             builder.trunc(val, ir.IntType(32)), timeout_ptr, zero, zero])


@intrinsic
def futex_wait(typingctx, ary, idx, val, timeout):
    """Sleep while the low 32 bits of ``ary[idx]`` (int64, 1-D) equal those
    of ``val``, at most ``timeout`` (an int64 (2,) array: seconds,
    nanoseconds); the kernel checks the value and sleeps in one step, so a
    change made before the call is never slept through."""
    if not _int64_cells(ary, idx) or not isinstance(val, types.Integer) or not (
            isinstance(timeout, types.Array) and timeout.dtype == types.int64):
        return None

    def codegen(context, builder, signature, args):
        ptr = _cell_pointer(context, builder, signature.args[0], args[0], args[1], signature.args[1])
        v = context.cast(builder, args[2], signature.args[2], types.int64)
        tarr = context.make_array(signature.args[3])(context, builder, args[3])
        tptr = builder.ptrtoint(tarr.data, ir.IntType(64))
        _futex_call(context, builder, ptr, _FUTEX_WAIT_PRIVATE, v, tptr)
        return context.get_dummy_value()

    return types.void(ary, idx, val, timeout), codegen


@intrinsic
def futex_wake(typingctx, ary, idx):
    """Wake every thread sleeping in :func:`futex_wait` on ``ary[idx]``."""
    if not _int64_cells(ary, idx):
        return None

    def codegen(context, builder, signature, args):
        ptr = _cell_pointer(context, builder, signature.args[0], args[0], args[1], signature.args[1])
        _futex_call(context, builder, ptr, _FUTEX_WAKE_PRIVATE, ir.Constant(ir.IntType(64), 0x7FFFFFFF),
                    ir.Constant(ir.IntType(64), 0))
        return context.get_dummy_value()

    return types.void(ary, idx), codegen



_SYS_CLOCK_GETTIME = 228  # x86-64
_CLOCK_THREAD_CPUTIME_ID = 3


@intrinsic
def thread_cpu_ns(typingctx, buf):
    """The calling thread's CPU time in ns (``clock_gettime`` of
    ``CLOCK_THREAD_CPUTIME_ID``); ``buf`` is an int64 (2,) array it uses."""
    if not (isinstance(buf, types.Array) and buf.dtype == types.int64):
        return None

    def codegen(context, builder, signature, args):
        i64 = ir.IntType(64)
        arr = context.make_array(signature.args[0])(context, builder, args[0])
        fnty = ir.FunctionType(i64, [i64], var_arg=True)
        fn = cgutils.get_or_insert_function(builder.module, fnty, "syscall")
        builder.call(fn, [ir.Constant(i64, _SYS_CLOCK_GETTIME), ir.Constant(i64, _CLOCK_THREAD_CPUTIME_ID),
                          builder.ptrtoint(arr.data, i64)])
        sec = builder.load(arr.data)
        nsec = builder.load(builder.gep(arr.data, [ir.Constant(ir.IntType(32), 1)]))
        return builder.add(builder.mul(sec, ir.Constant(i64, 1_000_000_000)), nsec)

    return types.int64(buf), codegen


@intrinsic
def cycle_counter(typingctx):
    """The processor's time-stamp counter (``rdtsc``): cheap, for the shares
    of a thread's time between its parts (not a clock of known rate)."""

    def codegen(context, builder, signature, args):
        fnty = ir.FunctionType(ir.IntType(64), [])
        fn = cgutils.get_or_insert_function(builder.module, fnty, "llvm.readcyclecounter")
        return builder.call(fn, [])

    return types.int64(), codegen
