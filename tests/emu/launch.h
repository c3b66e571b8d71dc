// launch.h: a kernel launch on the CPU for tests/emu/cuda_shim.h: a grid of blocks, each block warp
// by block, each block's threads as fibers (tests/kernel_emu.py, tests/fake_cupy.py).
#pragma once
#include <cstddef>
#include <functional>
#include <type_traits>
#include <utility>

static std::function<void()> emu_kernel;
static char emu_stacks[EMU_MAX_BLOCK][1 << 18];

static void emu_trampoline()
{
    emu_kernel();
    emu_fibers[emu_lane].done = true;
    swapcontext(&emu_fibers[emu_lane].ctx, &emu_scheduler);
}

// one launch of `grid` blocks of `block` threads; a block's threads run as fibers, the last first (so
// nothing may depend on thread order)
static void emu_launch(int grid, int block, std::function<void()> k)
{
    if (block < 1 || block > EMU_MAX_BLOCK || block % 32) emu_fail("a block must be whole warps, at most 1024 threads");
    emu_kernel = k;
    emu_nthreads = block;
    blockDim = {(unsigned)block, 1, 1};
    for (int b = 0; b < grid; ++b) {
        blockIdx = {(unsigned)b, 0, 0};
        for (int l = 0; l < block; ++l) {
            EmuFiber& f = emu_fibers[l];
            f.done = false;
            f.seq = 0;
            f.bars = 0;
            f.tid = {(unsigned)l, 0, 0};
            getcontext(&f.ctx);
            f.ctx.uc_stack.ss_sp = emu_stacks[l];
            f.ctx.uc_stack.ss_size = sizeof emu_stacks[l];
            f.ctx.uc_link = nullptr;
            makecontext(&f.ctx, emu_trampoline, 0);
        }
        for (int round = 0;; ++round) {
            bool all = true;
            for (int l = block - 1; l >= 0; --l)
                if (!emu_fibers[l].done) {
                    emu_lane = l;
                    swapcontext(&emu_scheduler, &emu_fibers[l].ctx);
                    all = false;
                }
            if (all) break;
            if (round > 100000) emu_fail("a block never finished (a shuffle or barrier waits for ever)");
        }
    }
}

// a kernel called with arguments given as an array of pointers to each value (cudaLaunchKernel's
// convention), for launches from Python through ctypes
template <class... A, std::size_t... I>
static void emu_apply(void (*k)(A...), void** a, std::index_sequence<I...>)
{
    k(*static_cast<std::remove_cv_t<std::remove_reference_t<A>>*>(a[I])...);
}
template <class... A>
static void emu_launch_args(void (*k)(A...), int grid, int block, void** a)
{
    emu_launch(grid, block, [&]() { emu_apply(k, a, std::index_sequence_for<A...>{}); });
}
// the size of each parameter, and whether it is a pointer: the caller checks what it passes
template <class... A>
static int emu_signature(void (*)(A...), long long* sizes, int* pointers, int cap)
{
    const long long s[] = {(long long)sizeof(A)..., 0};
    const int p[] = {(int)std::is_pointer_v<A>..., 0};
    const int n = (int)sizeof...(A);
    for (int q = 0; q < n && q < cap; ++q) { sizes[q] = s[q]; pointers[q] = p[q]; }
    return n;
}
