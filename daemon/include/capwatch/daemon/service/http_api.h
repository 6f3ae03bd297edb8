#pragma once
// The read-only HTTP API (cpp-httplib), served by capwatchd beside its scan
// loop. Every request opens the growth database read-only for itself
// (SQLite's WAL lets readers run while the daemon writes) and uses only
// prepared statements.
//
//   GET /                                     the web page (no token needed; it asks)
//   GET /healthz
//   GET /metrics                              Prometheus text
//   GET /api/v1/status
//   GET /api/v1/scans?limit=&before=          newest first, paged
//   GET /api/v1/scans/{id}
//   GET /api/v1/scans/{id}/{mosaic.png|overlay.jpg|labels.png|scan.json}
//   GET /api/v1/mushrooms?state=&limit=&after=   by id, 500 a page (Link: rel="next")
//   GET /api/v1/mushrooms/{id}
//   GET /api/v1/mushrooms/{id}/history[?format=csv]
//   GET /api/v1/harvest                       the ready list, in rail order, bed mm

#include "capwatch/daemon/common/config.h"

#include <nlohmann/json.hpp>

#include <filesystem>
#include <functional>
#include <memory>
#include <string>
#include <string_view>

namespace capwatch::app {

struct ApiOptions {
    std::string bind = "127.0.0.1";
    int port = 8080;                 // 0: any free port (tests)
    std::string token;               // required as "Authorization: Bearer <token>" when not empty
    double requests_per_s = 20.0;    // per client address; over that (a burst of twice as many): 429
    std::filesystem::path db_file;
    std::filesystem::path export_root;
    // The daemon's own state for /api/v1/status and /metrics.
    std::function<nlohmann::ordered_json()> status;
};

// The options the config gives (api.*, the database and export folder);
// `status` is left for the caller.
ApiOptions api_options(const Config& config);

// The web page served at / (daemon/web/index.html, embedded at build time).
const std::string& web_page_html();

// The bearer token check, in time that does not tell how much of a guess
// was right.
bool constant_time_equal(std::string_view given, std::string_view expected);

// Whether `bind` only reaches this machine.
bool is_loopback(const std::string& bind);

class ApiServer {
public:
    explicit ApiServer(ApiOptions options);
    ~ApiServer();  // stops serving
    ApiServer(const ApiServer&) = delete;
    ApiServer& operator=(const ApiServer&) = delete;

    // Binds and serves on a thread of its own. Throws std::runtime_error
    // naming the address when it cannot bind (the port in use).
    void start();
    void stop();
    int port() const { return m_port; }

private:
    struct Impl;
    std::unique_ptr<Impl> m_impl;
    int m_port = 0;
};

} // namespace capwatch::app
