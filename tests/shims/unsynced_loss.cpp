// An LD_PRELOAD shim for the power-cut test (test_power_cut.cpp): it keeps,
// for every regular file on the filesystem of CAPWATCH_POWERCUT_ROOT, a copy
// of its content as of its last fsync()/fdatasync(), in CAPWATCH_POWERCUT_SHADOW,
// named by inode. After a SIGKILL the test puts each file under the root back
// to that copy (powercut.h), which is what survives a power cut when the
// kernel had written back nothing since: every write not followed by an
// fsync is lost.
//
// Hand-written because no packaged tool does this in user space: CrashMonkey,
// dm-log-writes and ALICE need a kernel module, a block device or a tracer.
//
// unlink/rename/remove are wrapped only to forget the copy of an inode whose
// last name goes, so that a new file that reuses the inode number does not
// inherit it. Metadata (creates, renames, removals) is never rolled back:
// see powercut.h for what the model leaves out.
#include <cerrno>
#include <climits>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <string>

#include <dlfcn.h>
#include <fcntl.h>
#include <sys/stat.h>
#include <unistd.h>

namespace {

struct Config {
    bool active = false;
    dev_t dev = 0;
    std::string shadow;
};

const Config& config() {
    static const Config c = [] {
        Config out;
        const char* root = std::getenv("CAPWATCH_POWERCUT_ROOT");
        const char* shadow = std::getenv("CAPWATCH_POWERCUT_SHADOW");
        struct stat st {};
        if (root == nullptr || shadow == nullptr || ::stat(root, &st) != 0)
            return out;
        out.active = true;
        out.dev = st.st_dev;
        out.shadow = shadow;
        return out;
    }();
    return c;
}

template <typename Fn>
Fn next(const char* name) {
    return reinterpret_cast<Fn>(::dlsym(RTLD_NEXT, name));
}

// libc's own functions, for the shim's work on its copies: a call by name
// from here would come back to the wrappers below.
int real_rename(const char* from, const char* to) {
    static const auto real = next<int (*)(const char*, const char*)>("rename");
    return real(from, to);
}
int real_unlink(const char* path) {
    static const auto real = next<int (*)(const char*)>("unlink");
    return real(path);
}

std::string shadow_path(ino_t ino) { return config().shadow + "/" + std::to_string(ino); }

// The file's content now becomes its durable content: copied to a temporary
// name and renamed, so a kill in the middle leaves the previous copy (that
// fsync never returned). Any failure aborts: a model that silently stopped
// keeping copies would make the test prove nothing.
void remember(int fd) {
    const Config& c = config();
    struct stat st {};
    if (!c.active || ::fstat(fd, &st) != 0 || !S_ISREG(st.st_mode) || st.st_dev != c.dev)
        return;
    // The handle may be write-only: read the file through a handle of our own.
    const std::string self = "/proc/self/fd/" + std::to_string(fd);
    const int in = ::open(self.c_str(), O_RDONLY | O_CLOEXEC);
    if (in < 0)
        std::abort();
    const std::string dst = shadow_path(st.st_ino);
    const std::string tmp = dst + ".tmp";
    const int out = ::open(tmp.c_str(), O_WRONLY | O_CREAT | O_TRUNC | O_CLOEXEC, 0600);
    if (out < 0)
        std::abort();
    static thread_local char buf[1 << 16];
    off_t at = 0;
    for (;;) {
        const ssize_t n = ::pread(in, buf, sizeof buf, at);
        if (n < 0 && errno == EINTR)
            continue;
        if (n < 0)
            std::abort();
        if (n == 0)
            break;
        for (ssize_t done = 0; done < n;) {
            const ssize_t w = ::write(out, buf + done, static_cast<size_t>(n - done));
            if (w < 0)
                std::abort();
            done += w;
        }
        at += n;
    }
    ::close(in);
    ::close(out);
    if (real_rename(tmp.c_str(), dst.c_str()) != 0)
        std::abort();
}

// Before `path` loses its name: forget the copy if this was its last link.
void forget(int dirfd, const char* path) {
    const Config& c = config();
    struct stat st {};
    if (!c.active || ::fstatat(dirfd, path, &st, AT_SYMLINK_NOFOLLOW) != 0)
        return;
    if (S_ISREG(st.st_mode) && st.st_dev == c.dev && st.st_nlink == 1)
        real_unlink(shadow_path(st.st_ino).c_str());
}

} // namespace

extern "C" {

int fsync(int fd) {
    static const auto real = next<int (*)(int)>("fsync");
    const int rc = real(fd);
    if (rc == 0)
        remember(fd);
    return rc;
}

int fdatasync(int fd) {
    static const auto real = next<int (*)(int)>("fdatasync");
    const int rc = real(fd);
    if (rc == 0)
        remember(fd);
    return rc;
}

int unlink(const char* path) {
    forget(AT_FDCWD, path);
    return real_unlink(path);
}

int unlinkat(int dirfd, const char* path, int flags) {
    static const auto real = next<int (*)(int, const char*, int)>("unlinkat");
    if ((flags & AT_REMOVEDIR) == 0)
        forget(dirfd, path);
    return real(dirfd, path, flags);
}

int remove(const char* path) {
    static const auto real = next<int (*)(const char*)>("remove");
    forget(AT_FDCWD, path);
    return real(path);
}

int rename(const char* from, const char* to) {
    forget(AT_FDCWD, to);
    return real_rename(from, to);
}

int renameat(int fromfd, const char* from, int tofd, const char* to) {
    static const auto real = next<int (*)(int, const char*, int, const char*)>("renameat");
    forget(tofd, to);
    return real(fromfd, from, tofd, to);
}

int renameat2(int fromfd, const char* from, int tofd, const char* to, unsigned flags) {
    static const auto real = next<int (*)(int, const char*, int, const char*, unsigned)>("renameat2");
    forget(tofd, to);
    return real(fromfd, from, tofd, to, flags);
}

} // extern "C"
