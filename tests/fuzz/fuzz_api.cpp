// The HTTP API's paths and query strings, sent to a real ApiServer on a
// loopback port over a real socket, as a client on the farm LAN would.
// Every answer must be a well-formed status that is not 500 (a route that
// let an exception out); no answer at all is a crash too.
#include "capwatch/daemon/service/http_api.h"
#include "capwatch/storage/growth_db.h"

#include <arpa/inet.h>
#include <netinet/in.h>
#include <sys/socket.h>
#include <unistd.h>

#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <memory>
#include <string>

namespace {

struct Served {
    std::filesystem::path dir;
    std::unique_ptr<capwatch::app::ApiServer> server;
    Served() {
        dir = std::filesystem::temp_directory_path() / ("capwatch-fuzz-api-" + std::to_string(::getpid()));
        std::filesystem::create_directories(dir / "exports");
        (void)capwatch::storage::GrowthDb::open(dir / "growth.db"); // an empty database, migrated
        capwatch::app::ApiOptions o;
        o.port = 0;
        o.requests_per_s = 1e4;
        o.db_file = dir / "growth.db";
        o.export_root = dir / "exports";
        o.status = [] { return nlohmann::ordered_json{{"next_scan_at", "2025-03-18T09:00:00Z"}}; };
        server = std::make_unique<capwatch::app::ApiServer>(o);
        server->start();
    }
};

// One request; its status, or 0 when no status line came back.
int request_status(int port, const std::string& target) {
    const std::string request = "GET " + target + " HTTP/1.1\r\nHost: capwatch\r\nConnection: close\r\n\r\n";
    const int s = ::socket(AF_INET, SOCK_STREAM, 0);
    sockaddr_in a{};
    a.sin_family = AF_INET;
    a.sin_port = htons(static_cast<uint16_t>(port));
    ::inet_pton(AF_INET, "127.0.0.1", &a.sin_addr);
    if (::connect(s, reinterpret_cast<sockaddr*>(&a), sizeof a) != 0) {
        ::close(s);
        return 0;
    }
    ::send(s, request.data(), request.size(), MSG_NOSIGNAL);
    char head[16] = {};
    const ssize_t n = ::recv(s, head, sizeof head - 1, MSG_WAITALL);
    ::close(s);
    int status = 0;
    if (n < 12 || std::sscanf(head, "HTTP/1.1 %d", &status) != 1)
        return 0;
    return status;
}

} // namespace

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
    static Served served;
    std::string target;
    for (size_t i = 0; i < size && i < 2048; ++i)
        if (data[i] != '\r' && data[i] != '\n')
            target += static_cast<char>(data[i]);
    const int port = served.server->port();
    const int status = request_status(port, target);
    if (status == 0) {
        // httplib may answer a request line it refuses and close before it
        // has read the rest, and the reset can lose the answer: that is not
        // a failure. A server that no longer answers at all is.
        if (request_status(port, "/healthz") != 200) {
            std::fprintf(stderr, "after GET %s the server answers no more\n", target.c_str());
            std::abort();
        }
        return 0;
    }
    if (status == 500 || status < 100 || status > 599) {
        std::fprintf(stderr, "GET %s answered %d\n", target.c_str(), status);
        std::abort();
    }
    return 0;
}
