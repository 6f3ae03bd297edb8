#include "capwatch/daemon/common/allocator.h"

#if defined(__GLIBC__)
#include <malloc.h>
#endif

namespace capwatch::app {

bool keep_scan_buffers() {
#if defined(__GLIBC__)
    // A scan allocates and frees some 100 MB of frames, grids and mosaics in
    // blocks of 1-10 MB. By default glibc maps blocks above its (moving) mmap
    // threshold fresh from the kernel and gives the heap's free top back, so
    // each scan faulted its buffers in again, page by page. Measured here on
    // one core, a 17-frame stitch took 165-220 ms that way and 90-127 ms with
    // these settings, the same mosaic. Blocks up to 32 MB (glibc's ceiling
    // for the threshold on 64-bit) now come from the heap, and freed memory
    // stays there for the next scan: the resident size stays at its peak,
    // which capwatch-bench's daemon run measures.
    constexpr int kLargestHeapBlock = 32 << 20;
    constexpr int kKeepFreeTop = 256 << 20;
    return mallopt(M_MMAP_THRESHOLD, kLargestHeapBlock) == 1 && mallopt(M_TRIM_THRESHOLD, kKeepFreeTop) == 1;
#else
    return false;
#endif
}

} // namespace capwatch::app
