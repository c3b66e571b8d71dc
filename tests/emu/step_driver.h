// step_driver.h: appended after kernels/cells.cu, nlist.cu and step.cu (and cuda_shim.h before them)
// by tests/kernel_emu.py. Reads a state and neighbour list that a test wrote, runs what CudaBackend
// runs (prime when PRIME is 1, then STEPS steps numbered from STEP0, swapping the ping-pong buffers
// after each, then the contact listing) and writes the buffers back; the output is the next run's
// input, with a new list. With RESORT > 0 the device pipeline keeps the list itself, as
// CudaBackend._resort does: a re-sort (cell_keys, a sort of the packed keys, every row carried
// through the permutation, cell_ranges, build_list counting then writing) before prime and every
// RESORT steps; the list read from the input is then ignored.
// File format, both ways: int64 n, then each array as uint64 byte count + bytes, in the order of
// IN_ARRAYS / OUT_ARRAYS below.
//   usage: emu IN OUT STEPS PRIME STEP0 RESORT
#include <algorithm>
#include <type_traits>
#include <vector>
#include "launch.h"

static FILE* emu_in;
template <class T>
static std::vector<T> emu_read(size_t count)
{
    unsigned long long bytes = 0;
    if (fread(&bytes, 8, 1, emu_in) != 1 || bytes != count * sizeof(T)) emu_fail("input array of the wrong size");
    std::vector<T> v(count);
    if (count && fread(v.data(), sizeof(T), count, emu_in) != count) emu_fail("input file too short");
    return v;
}
template <class T>
static void emu_write(FILE* out, const std::vector<T>& v)
{
    const unsigned long long bytes = v.size() * sizeof(T);
    fwrite(&bytes, 8, 1, out);
    fwrite(v.data(), sizeof(T), v.size(), out);
}

int main(int argc, char** argv)
{
    if (argc != 7) emu_fail("usage: emu IN OUT STEPS PRIME STEP0 RESORT");
    emu_in = fopen(argv[1], "rb");
    long long n64 = 0;
    if (!emu_in || fread(&n64, 8, 1, emu_in) != 1) emu_fail("cannot read the input file");
    const int n = (int)n64, steps = atoi(argv[3]), prime = atoi(argv[4]), M = MATERIALS;
    const long long step0 = atoll(argv[5]);
    const int resort_every = atoi(argv[6]);
    // IN_ARRAYS: X V VH W WH ap alp rad mass mat tab ids hcount hidx hxi (X, V, W: the current buffers)
    std::vector<real4> X[2] = {emu_read<real4>(n), std::vector<real4>(n)};
    std::vector<real2> V[2] = {emu_read<real2>(n), std::vector<real2>(n)};
    std::vector<real4> VH = emu_read<real4>(n), VHN(n);     // v_half and the step's next one (they swap)
    std::vector<real4> W[2] = {emu_read<real4>(n), std::vector<real4>(n)};
    std::vector<real4> WH = emu_read<real4>(n);
    std::vector<real> ap = emu_read<real>(3 * (size_t)n), alp = emu_read<real>(3 * (size_t)n);
    std::vector<real> rad = emu_read<real>(n), mass = emu_read<real>(n);
    std::vector<int> mat = emu_read<int>(n);
    std::vector<creal> tab = emu_read<creal>((size_t)LAW_NPARAMS * M * M);
    std::vector<pid_t_> ids = emu_read<pid_t_>(n);
    std::vector<unsigned char> hcount = emu_read<unsigned char>(n);
    std::vector<unsigned int> hidx = emu_read<unsigned int>((size_t)SLOTS * n);
    std::vector<creal> hxi = emu_read<creal>(3 * (size_t)SLOTS * n);
    fclose(emu_in);
    std::vector<unsigned int> maxpath(1, 0);
    std::vector<unsigned long long> err(32, 0);
    std::vector<pid_t_> lpart((size_t)(SLOTS + NWALLS) * n, 0);
    std::vector<unsigned char> lcount(n, 0);
    int cur = 0;
    // emu_launch runs the whole grid before it returns, so the kernels may take the buffers by reference
    auto run = [&](int mode, long long step) {
        const int nx = 1 - cur;
        const int grid = (n + STEP_BLOCK - 1) / STEP_BLOCK;        // one thread per particle, as CudaBackend._launch
        auto kernel = mode == 0 ? dem_step : mode == 1 ? dem_prime : dem_contacts;
        emu_launch(grid, STEP_BLOCK, [&]() {
            kernel(X[cur].data(), V[cur].data(), X[nx].data(), V[nx].data(), VH.data(), mode == 2 ? VH.data() : VHN.data(),
                   W[cur].data(), W[nx].data(),
                   WH.data(), ap.data(), alp.data(), rad.data(), mass.data(), mat.data(), tab.data(), ids.data(),
                   hcount.data(), hidx.data(), hxi.data(), maxpath.data(), err.data(), lpart.data(), lcount.data(),
                   n, step, 0, n);
        });
        if (mode != 2) std::swap(VH, VHN);
    };
    auto gather = [&](auto& v, const std::vector<int>& perm, size_t row) {    // v[r*n + k] = v[r*n + perm[k]]
        for (size_t r = 0; r < v.size() / row; ++r) {
            auto old = std::vector<typename std::decay_t<decltype(v)>::value_type>(v.begin() + r * row,
                                                                                     v.begin() + (r + 1) * row);
            for (int k = 0; k < n; ++k) v[r * row + k] = old[perm[k]];
        }
    };
    auto resort = [&]() {            // CudaBackend._resort
        const int grid = (n + 127) / 128;
        std::vector<unsigned long long> packed(n);
        // (the emulated scenes' keys fit the high word: CudaBackend's sort_key_shift is 32 for them)
        static_assert(3 * HBITS <= 32, "the emulated re-sort packs the key above a 32-bit index");
        emu_launch(grid, 128, [&]() { cell_keys(X[cur].data(), packed.data(), n, 32); });
        std::sort(packed.begin(), packed.end());
        std::vector<int> perm(n);
        for (int k = 0; k < n; ++k) perm[k] = (int)(packed[k] & 0xFFFFFFFFull);
        gather(X[cur], perm, n); gather(VH, perm, n); gather(W[cur], perm, n); gather(WH, perm, n);
        gather(V[cur], perm, n); gather(rad, perm, n); gather(mass, perm, n); gather(mat, perm, n);
        gather(ids, perm, n); gather(ap, perm, n); gather(alp, perm, n);
        gather(hcount, perm, n); gather(hidx, perm, n); gather(hxi, perm, n);
        std::vector<int2> cells((size_t)NCX * NCY * NCZ, int2{0, 0});
        emu_launch(grid, 128, [&]() { cell_ranges(X[cur].data(), cells.data(), n); });
        std::vector<unsigned int> need(1, 0);
        auto build = [&](int mode) {
            emu_launch(grid, 128, [&]() {
                build_list(X[cur].data(), VH.data(), rad.data(), cells.data(), perm.data(), hcount.data(), hidx.data(),
                           hxi.data(), need.data(), err.data(), n, mode, (long long)0);
            });
        };
        build(0);                    // count
        if (need[0] > (unsigned)SLOTS) {
            fprintf(stderr, "NEED %u\n", need[0]);
            exit(4);                 // the harness builds again with more slots
        }
        build(1);                    // write
        for (auto& v : VH) v.w = 0;
        maxpath[0] = 0;
    };
    if (resort_every > 0) resort();
    if (prime) {                     // prime, then swap (CudaBackend.prime)
#ifndef FRICTION
        for (auto& e : hidx) e &= SLOT_MASK;     // a fresh start: nothing touched before
#endif
        run(1, step0);
        cur = 1 - cur;
    }
    for (int s = 0; s < steps; ++s) {
        if (resort_every > 0 && s > 0 && s % resort_every == 0) resort();
        run(0, step0 + s);
        cur = 1 - cur;
    }
    cur = 1 - cur;                   // the contact listing at the positions of the last step's forces
    run(2, steps);                   // (the previous buffer), as CudaBackend.contacts() after stepping
    cur = 1 - cur;
    FILE* out = fopen(argv[2], "wb");
    if (!out) emu_fail("cannot write the output file");
    fwrite(&n64, 8, 1, out);
    // OUT_ARRAYS: X V VH W WH ap alp hidx hxi err maxpath lcount lpart ids rad mass mat hcount
    emu_write(out, X[cur]); emu_write(out, V[cur]); emu_write(out, VH); emu_write(out, W[cur]); emu_write(out, WH);
    emu_write(out, ap); emu_write(out, alp); emu_write(out, hidx); emu_write(out, hxi); emu_write(out, err);
    emu_write(out, maxpath); emu_write(out, lcount); emu_write(out, lpart);
    emu_write(out, ids); emu_write(out, rad); emu_write(out, mass); emu_write(out, mat); emu_write(out, hcount);
    fclose(out);
    return 0;
}
