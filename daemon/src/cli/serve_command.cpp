// capwatch serve: the daemon's API and web page over a database and export
// folder, without the scan loop.
#include "capwatch/daemon/cli/commands.h"
#include "capwatch/daemon/service/http_api.h"
#include "capwatch/storage/growth_db.h"

#include <spdlog/spdlog.h>

#include <csignal>
#include <cstdio>

namespace capwatch::app {

int run_serve(const Config& config, const ServeOptions& opt) {
    ApiOptions a = api_options(config);
    a.bind = opt.bind.value_or(a.bind);
    a.port = opt.port.value_or(a.port);
    // The config's check sees api.bind only; --bind is checked here.
    if (!is_loopback(a.bind) && a.token.empty())
        throw std::runtime_error("serve: binding " + a.bind + " reaches other machines; set api.token in the config");
    a.db_file = opt.db.value_or(a.db_file);
    a.export_root = opt.exports.value_or(a.export_root);
    // Fail now on a missing or foreign file, not on the first request.
    (void)storage::GrowthDb::open(a.db_file, true);

    // Blocked before the server's thread starts, so that thread inherits the
    // mask and the signals reach only sigwait below.
    sigset_t stop_signals;
    sigemptyset(&stop_signals);
    sigaddset(&stop_signals, SIGINT);
    sigaddset(&stop_signals, SIGTERM);
    pthread_sigmask(SIG_BLOCK, &stop_signals, nullptr);

    ApiServer server(a);
    server.start();
    std::printf("serving %s on http://%s:%d/ (Ctrl-C stops)\n", a.db_file.string().c_str(), a.bind.c_str(),
                server.port());
    std::fflush(stdout);
    int sig = 0;
    sigwait(&stop_signals, &sig);
    spdlog::info("serve: stopping on signal {}", sig);
    server.stop();
    return 0;
}

} // namespace capwatch::app
