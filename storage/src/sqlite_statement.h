#pragma once
// Inside the growth database's sources only: the SQLite handle, a prepared
// statement finalised on every path, and the error that names the file.
// SQLite's C API is used directly; this is the thin RAII layer over it.

#include "capwatch/storage/growth_db.h"

#include <sqlite3.h>

#include <cstdint>
#include <filesystem>
#include <string>
#include <vector>

namespace capwatch::storage {

struct GrowthDb::Handle {
    sqlite3* db = nullptr;
    ~Handle() {
        if (db)
            sqlite3_close_v2(db); // statements are finalised by their owners first
    }
};

// How long a writer waits for another connection's lock before giving up.
inline constexpr int kBusyTimeoutMs = 5000;

// A lock held by another process is its own error: it names the likely
// cause, and the daemon may try again rather than give up on a scan.
[[noreturn]] inline void throw_db_error(sqlite3* db, const std::filesystem::path& file, const std::string& text) {
    const int code = sqlite3_errcode(db) & 0xff;
    if (code == SQLITE_BUSY || code == SQLITE_LOCKED)
        throw DbLocked(file.string() + ": locked by another process for over " + std::to_string(kBusyTimeoutMs / 1000) +
                       " s (" + text + "); is another capwatchd or a sqlite3 shell holding it?");
    if (code == SQLITE_FULL)
        throw DbFull(file.string() + ": " + text);
    throw DbError(file.string() + ": " + text);
}

// A prepared statement, finalised on every path.
class Statement {
public:
    Statement(sqlite3* db, const char* sql, const std::filesystem::path& file) : m_db(db), m_file(file) {
        if (sqlite3_prepare_v2(db, sql, -1, &m_stmt, nullptr) != SQLITE_OK)
            fail("prepare");
    }
    ~Statement() { sqlite3_finalize(m_stmt); }
    Statement(const Statement&) = delete;
    Statement& operator=(const Statement&) = delete;

    Statement& bind(int i, int64_t v) { return check(sqlite3_bind_int64(m_stmt, i, v)); }
    Statement& bind(int i, int v) { return bind(i, static_cast<int64_t>(v)); }
    Statement& bind(int i, double v) { return check(sqlite3_bind_double(m_stmt, i, v)); }
    Statement& bind(int i, const std::string& v) {
        return check(sqlite3_bind_text(m_stmt, i, v.c_str(), static_cast<int>(v.size()), SQLITE_TRANSIENT));
    }
    Statement& bind(int i, const std::vector<uint8_t>& v) {
        return check(sqlite3_bind_blob(m_stmt, i, v.data(), static_cast<int>(v.size()), SQLITE_TRANSIENT));
    }
    Statement& bind_null(int i) { return check(sqlite3_bind_null(m_stmt, i)); }
    // True while there is a row.
    bool step() {
        const int rc = sqlite3_step(m_stmt);
        if (rc == SQLITE_ROW)
            return true;
        if (rc != SQLITE_DONE)
            fail("step");
        return false;
    }
    void run() {
        while (step()) {
        }
        sqlite3_reset(m_stmt);
        sqlite3_clear_bindings(m_stmt);
    }
    int columns() const { return sqlite3_column_count(m_stmt); }
    std::string column_name(int col) const { return sqlite3_column_name(m_stmt, col); }
    std::string header_line() const {
        std::string h;
        for (int c = 0; c < columns(); ++c) {
            if (c)
                h += ',';
            h += column_name(c);
        }
        return h;
    }
    bool is_null(int col) const { return sqlite3_column_type(m_stmt, col) == SQLITE_NULL; }
    int64_t integer(int col) const { return sqlite3_column_int64(m_stmt, col); }
    double real(int col) const { return sqlite3_column_double(m_stmt, col); }
    std::string text(int col) const {
        const auto* t = sqlite3_column_text(m_stmt, col);
        return t ? reinterpret_cast<const char*>(t) : "";
    }
    std::vector<uint8_t> blob(int col) const {
        const auto* b = static_cast<const uint8_t*>(sqlite3_column_blob(m_stmt, col));
        return b ? std::vector<uint8_t>(b, b + sqlite3_column_bytes(m_stmt, col)) : std::vector<uint8_t>{};
    }

private:
    Statement& check(int rc) {
        if (rc != SQLITE_OK)
            fail("bind");
        return *this;
    }
    [[noreturn]] void fail(const char* what) const { throw_db_error(m_db, m_file, std::string(what) + ": " + sqlite3_errmsg(m_db)); }
    sqlite3* m_db;
    sqlite3_stmt* m_stmt = nullptr;
    const std::filesystem::path& m_file;
};

} // namespace capwatch::storage
