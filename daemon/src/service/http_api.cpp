#include "capwatch/daemon/service/http_api.h"

#include "capwatch/daemon/common/growth.h"
#include "capwatch/daemon/common/views.h"
#include "capwatch/storage/growth_db.h"

#include <httplib.h>
#include <spdlog/spdlog.h>

#include <algorithm>
#include <chrono>
#include <condition_variable>
#include <deque>
#include <fstream>
#include <mutex>
#include <sstream>
#include <string_view>
#include <thread>
#include <unordered_map>

namespace capwatch::app {
namespace fs = std::filesystem;

ApiOptions api_options(const Config& config) {
    ApiOptions a;
    a.bind = config.api.bind;
    a.port = config.api.port;
    a.token = config.api.token;
    a.requests_per_s = config.api.requests_per_s;
    a.db_file = config.storage.db_file();
    a.export_root = config.storage.export_root();
    return a;
}

bool constant_time_equal(std::string_view given, std::string_view expected) {
    // Time depends on the length of what was given, never on where it
    // first differs from the secret.
    unsigned diff = given.size() != expected.size() ? 1u : 0u;
    for (size_t i = 0; i < given.size(); ++i) {
        const unsigned char want = expected.empty() ? 0 : static_cast<unsigned char>(expected[i % expected.size()]);
        diff |= static_cast<unsigned char>(given[i]) ^ want;
    }
    return diff == 0;
}

bool is_loopback(const std::string& bind) {
    return bind == "127.0.0.1" || bind == "localhost" || bind == "::1" || bind.rfind("127.", 0) == 0;
}

namespace {

void send_json(httplib::Response& res, const Json& j, int status = 200) {
    res.status = status;
    // Replace, not throw: an error message may quote a client's path, and
    // bytes that are not UTF-8 there made dump() throw inside httplib's
    // error handler, which ended the daemon (found by tests/fuzz/fuzz_api).
    res.set_content(j.dump(2, ' ', false, Json::error_handler_t::replace) + "\n", "application/json");
}

void send_error(httplib::Response& res, int status, const std::string& message) {
    send_json(res, Json{{"error", message}}, status);
}

// A request that cannot be answered: its status and what to say.
struct HttpError {
    int status;
    std::string message;
};

int parse_int(const std::string& text, const std::string& what, long min, long max) {
    if (text.empty() || text.size() > 10 || text.find_first_not_of("0123456789") != std::string::npos)
        throw HttpError{400, what + " must be an integer in [" + std::to_string(min) + ", " + std::to_string(max) +
                                 "], got '" + text + "'"};
    const long v = std::stol(text);
    if (v < min || v > max)
        throw HttpError{400, what + " must be an integer in [" + std::to_string(min) + ", " + std::to_string(max) +
                                 "], got " + text};
    return static_cast<int>(v);
}

std::string scan_id_param(const std::string& text) {
    if (text.empty() || text.size() > 12 || text.find_first_not_of("0123456789") != std::string::npos)
        throw HttpError{400, "a scan id is decimal digits, got '" + text + "'"};
    return text;
}

// Token buckets, one per client address: `rate` a second, bursts of twice
// that. One busy client (a robot polling in a loop) runs out of its own
// tokens, not everyone's. The table is bounded: past `max_clients`, idle
// clients' buckets (full again) are forgotten first.
class RateLimits {
public:
    explicit RateLimits(double rate, size_t max_clients = 4096) : m_rate(rate), m_max(max_clients) {}
    bool take(const std::string& client) {
        const std::lock_guard lock(m_mutex);
        const auto now = std::chrono::steady_clock::now();
        auto it = m_buckets.find(client);
        if (it == m_buckets.end()) {
            if (m_buckets.size() >= m_max)
                forget_idle(now);
            it = m_buckets.emplace(client, Bucket{2 * m_rate, now}).first;
        }
        Bucket& b = it->second;
        b.tokens = std::min(2 * m_rate, b.tokens + m_rate * std::chrono::duration<double>(now - b.last).count());
        b.last = now;
        if (b.tokens < 1.0)
            return false;
        b.tokens -= 1.0;
        return true;
    }

private:
    struct Bucket {
        double tokens;
        std::chrono::steady_clock::time_point last;
    };
    void forget_idle(std::chrono::steady_clock::time_point now) {
        const double refill_s = 2.0; // a bucket idle this long is full: forgetting it changes nothing
        for (auto it = m_buckets.begin(); it != m_buckets.end();)
            it = std::chrono::duration<double>(now - it->second.last).count() > refill_s ? m_buckets.erase(it)
                                                                                          : std::next(it);
        if (m_buckets.size() >= m_max)
            m_buckets.erase(m_buckets.begin()); // all busy: an arbitrary one starts afresh
    }
    std::mutex m_mutex;
    double m_rate;
    size_t m_max;
    std::unordered_map<std::string, Bucket> m_buckets;
};

} // namespace

// Connections served at once; past it they wait for a thread.
constexpr size_t kMaxConnections = 256;

// A thread for each connection, up to `max_threads`, beyond which
// connections wait for one. httplib's default pool (a few threads) lets a
// handful of half-open connections (slowloris) hold every worker for the
// read timeout, and /healthz with them. An idle connection costs a thread
// stack's few kB of resident memory; the cap bounds it.
class ConnectionThreads : public httplib::TaskQueue {
public:
    explicit ConnectionThreads(size_t max_threads) : m_max(max_threads) {}
    ~ConnectionThreads() override { shutdown(); }

    void enqueue(std::function<void()> fn) override {
        const std::lock_guard lock(m_mutex);
        if (m_running >= m_max) {
            m_waiting.push_back(std::move(fn));
            return;
        }
        ++m_running;
        std::thread([this, job = std::move(fn)]() mutable { run(std::move(job)); }).detach();
    }

    // httplib calls it once its listening loop ends: every connection is
    // served (or times out) and closed before the server goes.
    void shutdown() override {
        std::unique_lock lock(m_mutex);
        m_idle.wait(lock, [this] { return m_running == 0; });
    }

private:
    void run(std::function<void()> job) {
        for (;;) {
            job(); // serves and closes the connection
            const std::lock_guard lock(m_mutex);
            if (m_waiting.empty()) {
                if (--m_running == 0)
                    m_idle.notify_all();
                return;
            }
            job = std::move(m_waiting.front());
            m_waiting.pop_front();
        }
    }

    std::mutex m_mutex;
    std::condition_variable m_idle;
    std::deque<std::function<void()>> m_waiting;
    size_t m_running = 0;
    size_t m_max;
};

struct ApiServer::Impl {
    ApiOptions opt;
    httplib::Server server;
    socket_t listening_socket = -1;
    std::thread thread;
    RateLimits rate_limits;
    explicit Impl(ApiOptions o) : opt(std::move(o)), rate_limits(opt.requests_per_s) {}

    storage::GrowthDb db() const {
        try {
            return storage::GrowthDb::open(opt.db_file, true);
        } catch (const storage::DbError& e) {
            throw HttpError{503, e.what()};
        }
    }

    // Runs a handler; HttpError and database errors become JSON errors.
    template <class F>
    httplib::Server::Handler guarded(F f) {
        return [f](const httplib::Request& req, httplib::Response& res) {
            try {
                f(req, res);
            } catch (const HttpError& e) {
                send_error(res, e.status, e.message);
            } catch (const storage::NotFound& e) {
                send_error(res, 404, e.what());
            } catch (const std::exception& e) {
                spdlog::error("api: {} {}: {}", req.method, req.path, e.what());
                send_error(res, 500, e.what());
            }
        };
    }

    void routes() {
        // httplib's default sets SO_REUSEPORT, with which a second daemon
        // would share the port silently; SO_REUSEADDR alone makes a port in
        // use an error, as it must be.
        server.set_socket_options([this](socket_t sock) {
            int yes = 1;
            ::setsockopt(sock, SOL_SOCKET, SO_REUSEADDR, &yes, sizeof yes);
            listening_socket = sock;
        });
        server.set_payload_max_length(8 * 1024);
        // httplib owns what this returns (it holds it in a unique_ptr).
        server.new_task_queue = [] { return new ConnectionThreads(kMaxConnections); };
        // A client that stops sending or reading lets go of its thread
        // within seconds, and a kept-alive connection serves a bounded
        // number of requests.
        server.set_read_timeout(5, 0);
        server.set_write_timeout(5, 0);
        server.set_keep_alive_timeout(5);
        server.set_keep_alive_max_count(100);
        server.set_pre_routing_handler([this](const httplib::Request& req, httplib::Response& res) {
            // The page and the health check hold no data: they are served
            // without the token, and the page asks for it.
            const bool open_path = req.path == "/healthz" || req.path == "/" || req.path == "/index.html";
            if (!open_path && !opt.token.empty() &&
                !constant_time_equal(req.get_header_value("Authorization"), "Bearer " + opt.token)) {
                res.set_header("WWW-Authenticate", "Bearer");
                send_error(res, 401, "a bearer token is required (Authorization: Bearer <api.token>)");
                return httplib::Server::HandlerResponse::Handled;
            }
            if (!rate_limits.take(req.remote_addr)) {
                res.set_header("Retry-After", "1");
                send_error(res, 429, "too many requests from " + req.remote_addr + "; at most " +
                                         std::to_string(opt.requests_per_s) + " a second per client");
                return httplib::Server::HandlerResponse::Handled;
            }
            return httplib::Server::HandlerResponse::Unhandled;
        });
        // Read-only: other methods are refused as such, not as unknown paths.
        const auto refuse = [](const httplib::Request&, httplib::Response& res) {
            res.set_header("Allow", "GET");
            send_error(res, 405, "the API is read-only: GET only");
        };
        server.Post(".*", refuse);
        server.Put(".*", refuse);
        server.Delete(".*", refuse);
        server.Patch(".*", refuse);
        server.set_error_handler([](const httplib::Request& req, httplib::Response& res) {
            if (res.body.empty())
                send_error(res, res.status, "no such resource: " + req.path);
        });

        server.Get("/healthz", [](const httplib::Request&, httplib::Response& res) { res.set_content("ok\n", "text/plain"); });

        const auto page = [](const httplib::Request&, httplib::Response& res) {
            res.set_header("Cache-Control", "no-cache");
            res.set_header("Content-Security-Policy",
                           "default-src 'self'; img-src 'self' blob:; script-src 'unsafe-inline'; style-src 'unsafe-inline'");
            res.set_content(web_page_html(), "text/html; charset=utf-8");
        };
        server.Get("/", page);
        server.Get("/index.html", page);

        server.Get("/api/v1/status", guarded([this](const httplib::Request&, httplib::Response& res) {
                       Json j = opt.status ? opt.status() : Json::object();
                       j["version"] = CAPWATCH_VERSION;
                       const storage::GrowthDb d = db();
                       const auto last = d.scans(1);
                       j["last_scan"] = last.empty() ? Json() : scan_json(last.back());
                       send_json(res, j);
                   }));

        server.Get("/api/v1/scans", guarded([this](const httplib::Request& req, httplib::Response& res) {
                       const int limit = req.has_param("limit") ? parse_int(req.get_param_value("limit"), "limit", 1, 1000) : 50;
                       const std::string before = req.has_param("before") ? scan_id_param(req.get_param_value("before")) : "";
                       Json list = Json::array();
                       for (const auto& s : db().scans_before(before, limit))
                           list.push_back(scan_links(scan_json(s), s.scan_id));
                       send_json(res, list);
                   }));

        server.Get(R"(/api/v1/scans/([^/]+))", guarded([this](const httplib::Request& req, httplib::Response& res) {
                       const std::string id = scan_id_param(req.matches[1]);
                       const auto s = db().scan(id);
                       if (!s)
                           throw HttpError{404, "no scan " + id};
                       send_json(res, scan_links(scan_json(*s), id));
                   }));

        server.Get(R"(/api/v1/scans/([^/]+)/([^/]+))", guarded([this](const httplib::Request& req, httplib::Response& res) {
                       const std::string id = scan_id_param(req.matches[1]);
                       const std::string name = req.matches[2];
                       // Four names; nothing built from the request reaches the file system.
                       static const std::pair<const char*, const char*> kFiles[] = {
                           {"mosaic.png", "image/png"},
                           {"overlay.jpg", "image/jpeg"},
                           {"labels.png", "image/png"},
                           {"scan.json", "application/json"}};
                       const auto it = std::find_if(std::begin(kFiles), std::end(kFiles),
                                                    [&](const auto& k) { return name == k.first; });
                       if (it == std::end(kFiles))
                           throw HttpError{404, "a scan has mosaic.png, overlay.jpg, labels.png and scan.json, not '" +
                                                    name + "'"};
                       std::ifstream in(opt.export_root / id / it->first, std::ios::binary);
                       if (!in)
                           throw HttpError{404, "scan " + id + " has no " + it->first + " (no export, or retention removed it)"};
                       std::stringstream bytes;
                       bytes << in.rdbuf();
                       res.set_content(bytes.str(), it->second);
                   }));

        server.Get("/api/v1/mushrooms", guarded([this](const httplib::Request& req, httplib::Response& res) {
                       std::optional<std::string> state;
                       if (req.has_param("state")) {
                           state = req.get_param_value("state");
                           if (*state != "ready" && *state != "growing" && *state != "harvested" && *state != "lost")
                               throw HttpError{400, "state must be ready, growing, harvested or lost, got '" + *state + "'"};
                       }
                       // Paged: a year holds some 55,000 mushrooms, each growth
                       // figure a history query.
                       const int limit = req.has_param("limit") ? parse_int(req.get_param_value("limit"), "limit", 1, 5000) : 500;
                       const int after = req.has_param("after")
                                             ? parse_int(req.get_param_value("after"), "after", 0, 2147483647)
                                             : 0;
                       const storage::GrowthDb d = db();
                       Json list = Json::array();
                       const auto rows = d.mushrooms(state, after, limit);
                       for (const auto& m : rows)
                           list.push_back(mushroom_json(m, growth_of(d, m.id)));
                       if (static_cast<int>(rows.size()) == limit)
                           res.set_header("Link", "</api/v1/mushrooms?after=" + std::to_string(rows.back().id) +
                                                      "&limit=" + std::to_string(limit) +
                                                      (state ? "&state=" + *state : "") + ">; rel=\"next\"");
                       send_json(res, list);
                   }));

        server.Get(R"(/api/v1/mushrooms/([^/]+))", guarded([this](const httplib::Request& req, httplib::Response& res) {
                       const int id = parse_int(req.matches[1], "a mushroom id", 1, 2147483647);
                       const storage::GrowthDb d = db();
                       const auto m = d.mushroom(id);
                       if (!m)
                           throw HttpError{404, "no mushroom " + std::to_string(id)};
                       Json j = mushroom_json(*m, growth_of(d, id));
                       j["history"] = "/api/v1/mushrooms/" + std::to_string(id) + "/history";
                       send_json(res, j);
                   }));

        server.Get(R"(/api/v1/mushrooms/([^/]+)/history)", guarded([this](const httplib::Request& req, httplib::Response& res) {
                       const int id = parse_int(req.matches[1], "a mushroom id", 1, 2147483647);
                       const auto rows = db().history(id); // NotFound: 404
                       const std::string format = req.has_param("format") ? req.get_param_value("format") : "json";
                       if (format == "csv") {
                           std::string csv = std::string(kHistoryCsvHeader) + "\n";
                           for (const auto& o : rows)
                               csv += observation_csv(o) + "\n";
                           res.set_content(csv, "text/csv");
                       } else if (format == "json") {
                           send_json(res, history_json(id, rows));
                       } else {
                           throw HttpError{400, "format must be json or csv, got '" + format + "'"};
                       }
                   }));

        server.Get("/api/v1/summary", guarded([this](const httplib::Request&, httplib::Response& res) {
                       send_json(res, bed_summary_json(db()));
                   }));

        server.Get("/api/v1/gaps", guarded([this](const httplib::Request& req, httplib::Response& res) {
                       const int limit = req.has_param("limit") ? parse_int(req.get_param_value("limit"), "limit", 1, 1000) : 50;
                       const auto rows = db().gaps(limit); // newest last
                       Json list = Json::array();
                       for (auto it = rows.rbegin(); it != rows.rend(); ++it)
                           list.push_back({{"slot_at", it->slot_at},
                                           {"ended_at", it->ended_at.empty() ? Json(nullptr) : Json(it->ended_at)},
                                           {"reason", it->reason}});
                       send_json(res, list);
                   }));

        server.Get("/api/v1/harvest", guarded([this](const httplib::Request&, httplib::Response& res) {
                       const storage::GrowthDb d = db();
                       send_json(res, harvest_json(harvest_order(d.mushrooms(std::string("ready")))));
                   }));

        server.Get("/metrics", guarded([this](const httplib::Request&, httplib::Response& res) {
                       const storage::GrowthDb d = db();
                       std::ostringstream m;
                       m << "# HELP capwatch_scans_total Scans stored, by outcome.\n# TYPE capwatch_scans_total counter\n";
                       for (const auto& [status, n] : d.counts("scans"))
                           m << "capwatch_scans_total{status=\"" << status << "\"} " << n << "\n";
                       m << "# HELP capwatch_mushrooms Mushrooms tracked, by state.\n# TYPE capwatch_mushrooms gauge\n";
                       for (const auto& [state, n] : d.counts("mushrooms"))
                           m << "capwatch_mushrooms{state=\"" << state << "\"} " << n << "\n";
                       const auto last = d.scans(1);
                       if (!last.empty()) {
                           m << "# HELP capwatch_last_scan_stage_ms The last scan's stage durations.\n"
                                "# TYPE capwatch_last_scan_stage_ms gauge\n";
                           const auto timing = nlohmann::json::parse(last.back().timing_json, nullptr, false);
                           if (timing.is_object())
                               for (const auto& [stage, ms] : timing.items())
                                   if (ms.is_number())
                                       m << "capwatch_last_scan_stage_ms{stage=\"" << stage << "\"} " << ms.get<double>() << "\n";
                           m << "capwatch_last_scan_caps " << last.back().mushrooms << "\n";
                       }
                       const Json status = opt.status ? opt.status() : Json::object();
                       if (status.contains("disk_free_bytes"))
                           m << "# TYPE capwatch_disk_free_bytes gauge\ncapwatch_disk_free_bytes "
                             << status["disk_free_bytes"].get<double>() << "\n";
                       res.set_content(m.str(), "text/plain; version=0.0.4");
                   }));
    }

    static Json scan_links(Json j, const std::string& id) {
        const std::string base = "/api/v1/scans/" + id;
        j["links"] = {{"self", base},
                      {"mosaic", base + "/mosaic.png"},
                      {"overlay", base + "/overlay.jpg"},
                      {"labels", base + "/labels.png"},
                      {"export", base + "/scan.json"}};
        return j;
    }
};

ApiServer::ApiServer(ApiOptions options) : m_impl(std::make_unique<Impl>(std::move(options))) { m_impl->routes(); }

ApiServer::~ApiServer() { stop(); }

void ApiServer::start() {
    const ApiOptions& o = m_impl->opt;
    if (o.port == 0)
        m_port = m_impl->server.bind_to_any_port(o.bind);
    else
        m_port = m_impl->server.bind_to_port(o.bind, o.port) ? o.port : -1;
    if (m_port <= 0)
        throw std::runtime_error("api: cannot listen on " + o.bind + ":" + std::to_string(o.port) +
                                 " (in use by another program, or not an address of this machine)");
    // Debian's libcpp-httplib listens with a backlog of 5: a burst of
    // connections (a flood, or only many clients at once) then waits a
    // second for each SYN to be sent again. listen() again raises it.
    if (m_impl->listening_socket >= 0)
        ::listen(m_impl->listening_socket, static_cast<int>(kMaxConnections));
    m_impl->thread = std::thread([this] { m_impl->server.listen_after_bind(); });
    // Until the loop runs, httplib's stop() would be lost and the loop never
    // end: return only once it serves.
    const auto until = std::chrono::steady_clock::now() + std::chrono::seconds(5);
    while (!m_impl->server.is_running() && std::chrono::steady_clock::now() < until)
        std::this_thread::sleep_for(std::chrono::milliseconds(2));
}

void ApiServer::stop() {
    if (m_impl->thread.joinable()) {
        m_impl->server.stop();
        m_impl->thread.join();
    }
}

} // namespace capwatch::app
