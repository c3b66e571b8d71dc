// common.cuh: types, compile-time scene switches and constants shared by every kernel.
// Reads/writes no buffers. kernel_loader.defines passes the scene's switches and constants (-D, exact
// literals); a constant it does not pass stops the build below, since a stand-in value would compile
// some other scene than the one run.
//
// Feature switches (from pydem.model.Features), absent = off:  FRICTION ROTATION POLY PERIODIC_X/Y/Z
//   GRAVITY DAMPING CLAMP EXTRAP EXTRAP2 HAS_BETA ; layout: REAL_DOUBLE (state in double),
//   CREAL_DOUBLE (contact math in double), ID64 (64-bit ids on the device).
// Scene constants (required): NWALLS=W MATERIALS=M SLOTS (history slots) and the P_* numbers, NC*, HBITS,
//   WALLS_INIT and WALL_MAT_INIT (each wall's geometry row, wall_geometry.cuh, and material; with walls
//   only), the wall kinds WALL_HOLE_PLATE/SLOT_PLATE/CYLINDER/CONE and, where walls move, WALL_MOTION with
//   WALL_NSEG, WALL_AXIS_INIT, WALL_SEGS_INIT, WALL_UNTIL_INIT (walls.cuh); the contact law's LAW_<NAME>,
//   LAW_PARAMS and P_LAW_<name> (contact_laws.cuh).
#pragma once

// the first scene constant missing, by name (kernel_loader.defines passes them all)
#if !defined(NWALLS)
#error "scene constant NWALLS is not defined"
#elif !defined(MATERIALS)
#error "scene constant MATERIALS is not defined"
#elif !defined(SLOTS)
#error "scene constant SLOTS is not defined"
#elif !defined(P_DT)
#error "scene constant P_DT is not defined"
#elif !defined(P_HALF)
#error "scene constant P_HALF is not defined"
#elif !defined(P_PRIME_HALF)
#error "scene constant P_PRIME_HALF is not defined"
#elif !defined(P_R)
#error "scene constant P_R is not defined"
#elif !defined(P_M)
#error "scene constant P_M is not defined"
#elif !defined(P_INVM)
#error "scene constant P_INVM is not defined"
#elif !defined(P_INVI)
#error "scene constant P_INVI is not defined"
#elif !defined(P_MEFF)
#error "scene constant P_MEFF is not defined"
#elif !defined(LAW_PARAMS)
#error "scene constant LAW_PARAMS is not defined"
#elif !defined(P_GX)
#error "scene constant P_GX is not defined"
#elif !defined(P_GY)
#error "scene constant P_GY is not defined"
#elif !defined(P_GZ)
#error "scene constant P_GZ is not defined"
#elif !defined(P_LOX)
#error "scene constant P_LOX is not defined"
#elif !defined(P_LOY)
#error "scene constant P_LOY is not defined"
#elif !defined(P_LOZ)
#error "scene constant P_LOZ is not defined"
#elif !defined(P_HIX)
#error "scene constant P_HIX is not defined"
#elif !defined(P_HIY)
#error "scene constant P_HIY is not defined"
#elif !defined(P_HIZ)
#error "scene constant P_HIZ is not defined"
#elif !defined(P_LX)
#error "scene constant P_LX is not defined"
#elif !defined(P_LY)
#error "scene constant P_LY is not defined"
#elif !defined(P_LZ)
#error "scene constant P_LZ is not defined"
#elif !defined(P_CWX)
#error "scene constant P_CWX is not defined"
#elif !defined(P_CWY)
#error "scene constant P_CWY is not defined"
#elif !defined(P_CWZ)
#error "scene constant P_CWZ is not defined"
#elif !defined(NCX)
#error "scene constant NCX is not defined"
#elif !defined(NCY)
#error "scene constant NCY is not defined"
#elif !defined(NCZ)
#error "scene constant NCZ is not defined"
#elif !defined(HBITS)
#error "scene constant HBITS is not defined"
#elif !defined(P_SKIN)
#error "scene constant P_SKIN is not defined"
#elif !defined(P_STALE)
#error "scene constant P_STALE is not defined"
#elif !defined(P_MAXOV)
#error "scene constant P_MAXOV is not defined"
#elif NWALLS > 0 && !defined(WALLS_INIT)
#error "scene constant WALLS_INIT is not defined"
#elif NWALLS > 0 && !defined(WALL_MAT_INIT)
#error "scene constant WALL_MAT_INIT is not defined"
#elif defined(WALL_MOTION) && !defined(WALL_NSEG)
#error "scene constant WALL_NSEG is not defined"
#elif defined(WALL_MOTION) && !defined(WALL_AXIS_INIT)
#error "scene constant WALL_AXIS_INIT is not defined"
#elif defined(WALL_MOTION) && !defined(WALL_SEGS_INIT)
#error "scene constant WALL_SEGS_INIT is not defined"
#elif defined(WALL_MOTION) && !defined(WALL_UNTIL_INIT)
#error "scene constant WALL_UNTIL_INIT is not defined"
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
