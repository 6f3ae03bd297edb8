#pragma once
// Named points where a test may kill the process on purpose, as SQLite's
// own tests inject crashes: with CAPWATCH_CRASH_AT=<name>:<n> in the
// environment, the n-th pass through crash_point("<name>") sends SIGKILL to
// the process itself. tests/integration/test_crash.cpp walks the daemon's
// points (capture, processing, store, export, raw frames, retention) and
// checks what a restart finds. Unset, a point costs one relaxed load.
//
// The points, in the order a scan passes them: capture.frame (each frame
// grabbed), process.start, export.staged (the export's files written, not
// yet in place), db.before_commit, db.committed, export.done, raw.frame
// (each raw frame pair written), raw.done, retention.remove (each folder
// removed), run.begin (a start recorded, not committed).

namespace capwatch::storage {

void crash_point(const char* name);

} // namespace capwatch::storage
