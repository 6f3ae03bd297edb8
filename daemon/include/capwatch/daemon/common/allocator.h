#pragma once
// How the programs ask the C library's allocator to treat scan-sized
// buffers. Called once, first thing in main().

namespace capwatch::app {

// Keeps the memory of one scan's buffers for the next scan instead of
// handing it back to the kernel and faulting it in again. Returns false
// where the C library offers no such setting (not glibc), which is no error.
bool keep_scan_buffers();

} // namespace capwatch::app
