// common.cuh: types, compile-time scene switches and constants shared by every kernel.
// Reads/writes no buffers. Every switch has a default so each file compiles alone (CI compiles
// with nvcc under the -D sets of the shipped scenes; the loader passes the scene's own values).
//
// Feature switches (from pydem.model.Features):  FRICTION ROTATION POLY NWALLS=W PERIODIC_X/Y/Z
//   GRAVITY DAMPING MATERIALS=M CLAMP EXTRAP EXTRAP2 HAS_BETA ; layout: REAL_DOUBLE (state in double),
//   CREAL_DOUBLE (contact math in double), ID64 (64-bit ids on the device), SLOTS (history slots).
#pragma once

#ifndef NWALLS
#define NWALLS 0
#endif
#ifndef MATERIALS
#define MATERIALS 1
#endif
#ifndef SLOTS
#define SLOTS 12
#endif

#ifdef REAL_DOUBLE
typedef double real;
struct __align__(32) real4 { double x, y, z, w; };
struct __align__(16) real2 { double x, y; };
#else
typedef float real;
typedef float4 real4;
typedef float2 real2;
#endif
#ifdef CREAL_DOUBLE
typedef double creal;
#else
typedef float creal;
#endif
#ifdef ID64
typedef long long pid_t_;
#else
typedef int pid_t_;
#endif

// ---- scene constants (the loader passes exact literals; defaults are sc-dense's) ----
#ifndef P_DT
#define P_DT 1.6e-6
#endif
#ifndef P_HALF
#define P_HALF 8.0e-7
#endif
#ifndef P_PRIME_HALF          // 0.5*dt as numpy's prime uses it
#define P_PRIME_HALF 8.0e-7
#endif
#ifndef P_R                   // monodisperse radius, mass, 1/m, 1/I
#define P_R 5.0e-4
#endif
#ifndef P_M
#define P_M 1.308996938995747e-06
#endif
#ifndef P_INVM
#define P_INVM 763943.7268410976
#endif
#ifndef P_INVI
#define P_INVI 7639437268.410976
#endif
#ifndef P_MEFF                // monodisperse m_eff = m*m/(m+m), computed as numpy does
#define P_MEFF 6.544984694978735e-07
#endif
#ifndef P_K                   // one-material contact law
#define P_K 1000.0
#endif
#ifndef P_GAMMA
#define P_GAMMA 0.0131
#endif
#ifndef P_2BETA
#define P_2BETA 0.0
#endif
#ifndef P_KT
#define P_KT 285.7142857142857
#endif
#ifndef P_GAMMAT
#define P_GAMMAT 0.0
#endif
#ifndef P_MU
#define P_MU 0.5
#endif
#ifndef P_GX
#define P_GX 0.0
#endif
#ifndef P_GY
#define P_GY 0.0
#endif
#ifndef P_GZ
#define P_GZ -9.81
#endif
#ifndef P_LOX
#define P_LOX 0.0
#define P_LOY 0.0
#define P_LOZ 0.0
#endif
#ifndef P_HIX
#define P_HIX 0.1
#define P_HIY 0.1
#define P_HIZ 0.1
#endif
#ifndef P_LX                  // box edges (periodic image shifts)
#define P_LX 0.1
#define P_LY 0.1
#define P_LZ 0.1
#endif
#ifndef P_CWX                 // cell widths
#define P_CWX 1.1e-3
#define P_CWY 1.1e-3
#define P_CWZ 1.1e-3
#endif
#ifndef NCX
#define NCX 90
#define NCY 90
#define NCZ 90
#endif
#ifndef HBITS
#define HBITS 7
#endif
#ifndef P_SKIN
#define P_SKIN 1.0e-4
#endif
#ifndef P_STALE               // largest path since the list build that keeps the list valid (skin/2)
#define P_STALE 5.0e-5
#endif
#ifndef P_MAXOV
#define P_MAXOV 0.5
#endif
#ifndef WALLS_INIT            // per wall: point xyz, normal xyz, material
#define WALLS_INIT {{0,0,0, 0,0,1, 0}}
#endif

// ---- error flags written by kernels (host raises at the end of advance) ----
#define ERR_NONFINITE   1ull
#define ERR_LEFT_X      2ull
#define ERR_LEFT_Y      4ull
#define ERR_LEFT_Z      8ull
#define ERR_OVERLAP     16ull
#define ERR_SLOTS       32ull
#define ERR_STALE       64ull
#define ERR_RECORDS     14
// err[0]: OR of flags; err[1]: number of records; err[2+2k]: (step << 8) | flag, err[3+2k]: index

__device__ __forceinline__ void report(unsigned long long* err, unsigned long long flag, long long step, int idx)
{
    atomicOr(err, flag);
    unsigned long long k = atomicAdd(err + 1, 1ull);
    if (k < ERR_RECORDS) {
        err[2 + 2 * k] = ((unsigned long long)step << 8) | flag;
        err[3 + 2 * k] = (unsigned long long)idx;
    }
}

// ---- neighbour-list slot entries (history.cuh): bit 31 = touching at the last step; low 31 bits =
// the partner's sorted index, or a wall code WALL_CODE(w) (walls are listed in frictional builds only)
#define SLOT_TOUCH 0x80000000u
#define SLOT_MASK  0x7FFFFFFFu
#define WALL_CODE(w) (SLOT_MASK - (unsigned)(w))
#define IS_WALL(code) ((code) > SLOT_MASK - 64u)

struct c3 { creal x, y, z; };
struct r3 { real x, y, z; };
__device__ __forceinline__ c3 mk3(creal x, creal y, creal z) { c3 r; r.x = x; r.y = y; r.z = z; return r; }
__device__ __forceinline__ c3 add(c3 a, c3 b) { return mk3(a.x + b.x, a.y + b.y, a.z + b.z); }
__device__ __forceinline__ c3 sub(c3 a, c3 b) { return mk3(a.x - b.x, a.y - b.y, a.z - b.z); }
__device__ __forceinline__ c3 scale(c3 a, creal s) { return mk3(a.x * s, a.y * s, a.z * s); }
__device__ __forceinline__ creal dot(c3 a, c3 b) { return a.x * b.x + a.y * b.y + a.z * b.z; }
__device__ __forceinline__ c3 cross(c3 a, c3 b)
{
    return mk3(a.y * b.z - a.z * b.y, a.z * b.x - a.x * b.z, a.x * b.y - a.y * b.x);
}

// cell coordinate of a position on one axis (double, as pydem.neighbors.CellGrid.cell_coords)
__device__ __forceinline__ int cell_of(double x, double lo, double w, int nc, bool periodic)
{
    int c = (int)floor((x - lo) / w);
    if (!periodic) c = c < 0 ? 0 : (c >= nc ? nc - 1 : c);
    return c;
}
