/*
 * A seeded std::random_device for the fTetWild child process (see tetmesh.tetrahedralize_shell).
 *
 * fTetWild (pytetwild 0.2.3 ships commit d7d99bb) shuffles the order in which it inserts the input
 * triangles with a generator seeded from std::random_device (TriangleInsertion.cpp, sort_input_faces),
 * and pytetwild exposes no way around it (fTetWild's `not_sort_input` is not passed through). So the same
 * shell gave a different mesh on every run: 10,068 to 10,276 tets for the demo skin at the test settings.
 *
 * Loaded with LD_PRELOAD into the child only, this library defines the one libstdc++ function that
 * draws from the device, std::random_device::_M_getval(), as a PCG-style LCG seeded from the environment
 * variable FACECLONING_TETWILD_SEED. Measured: three runs at 1 and at 2 threads gave the same points and
 * tets to the last bit. Nothing else in the process calls it.
 *
 * It needs no Python headers and is never imported: it is declared an extension module only so that
 * `pip install` compiles it (importing it fails: it defines no PyInit function).
 */
#include <stdint.h>
#include <stdlib.h>

static uint64_t state;
static int seeded;

/* unsigned int std::random_device::_M_getval() */
unsigned int _ZNSt13random_device9_M_getvalEv(void *self) {
    (void)self;
    if (!seeded) {
        const char *seed = getenv("FACECLONING_TETWILD_SEED");
        state = 0x853c49e6748fea9bULL ^ (seed ? strtoull(seed, NULL, 10) : 0ULL);
        seeded = 1;
    }
    state = state * 6364136223846793005ULL + 1442695040888963407ULL;
    return (unsigned int)(state >> 32);
}
