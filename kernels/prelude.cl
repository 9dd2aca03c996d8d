// sdfmesh prelude: the types every kernel is written in.
//
// Every SDF function works on LANES points at once, as three vectors (x, y, z).
// PoCL turns these element-wise vector operations into SIMD code; one point per
// work-item runs about 20-40x slower on the CPU.  The same source compiles for
// float or double precision (SDF_DOUBLE), so `--precision double` needs no
// second copy of any node.

// LANES comes from the build (-DLANES, sdfmesh/interface.py: build_defines), where the
// host pads its arrays by the same number.  The vector types below are 16 wide.
#ifndef LANES
#error "LANES is not defined: build through sdfmesh.runtime.Runtime.build"
#elif LANES != 16
#error "LANES must be 16: vreal, vmask and LANE_INDEX are 16-wide vectors"
#endif

#if SDF_DOUBLE
#pragma OPENCL EXTENSION cl_khr_fp64 : enable
typedef double real;
typedef double16 vreal;
typedef long16 vmask;           // what a double16 comparison returns
#define convert_vreal convert_double16
#define vload_real vload16
#define vstore_real vstore16
#else
typedef float real;
typedef float16 vreal;
typedef int16 vmask;            // what a float16 comparison returns
#define convert_vreal convert_float16
#define vload_real vload16
#define vstore_real vstore16
#endif

// Lane offsets 0..15, used to give each lane of a work-item its own sample.
#define LANE_INDEX ((int16)(0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15))

// where(mask, a, b): a where mask is set, else b.  The ?: operator on a vector
// mask selects by each lane's sign bit, as select(b, a, mask) does, but PoCL
// calls select() out of line (spilling every live vector register) and inlines
// the operator: 5-10% of a noise scene's render.
#define where(mask, a, b) ((mask) ? (a) : (b))

// Lengths, vmod and inline stand-ins for the builtins follow in nodes/inline_math.cl,
// which every scene's source pastes right after this file (codegen.generate).
