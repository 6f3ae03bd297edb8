#include "capwatch/daemon/mqtt/client.h"

#include <mosquitto.h>

#include <algorithm>
#include <cerrno>
#include <chrono>
#include <cstring>
#include <mutex>
#include <thread>

namespace capwatch::app::mqtt {

namespace {

// mosquitto_lib_init() is not thread-safe and must run once per process.
void init_library() {
    static std::once_flag once;
    std::call_once(once, [] { mosquitto_lib_init(); });
}

std::string what(int rc) {
    if (rc == MOSQ_ERR_ERRNO)
        return std::string("system error: ") + std::strerror(errno);
    return mosquitto_strerror(rc);
}

} // namespace

// libmosquitto calls back into C; these forward to the Connection.
struct Callbacks {
    static void on_connect(mosquitto*, void* self, int rc) {
        auto* c = static_cast<Connection*>(self);
        c->m_connack = rc;
        c->m_connected = rc == 0;
        if (rc != 0)
            c->m_error = std::string("refused: ") + mosquitto_connack_string(rc);
    }
    static void on_disconnect(mosquitto*, void* self, int rc) {
        auto* c = static_cast<Connection*>(self);
        c->m_connected = false;
        if (c->m_error.empty())
            c->m_error = rc == 0 ? "disconnected" : "connection lost (" + what(rc) + ")";
    }
    static void on_publish(mosquitto*, void* self, int mid) { static_cast<Connection*>(self)->m_acked.push_back(mid); }
    static void on_message(mosquitto*, void* self, const mosquitto_message* m) {
        auto* c = static_cast<Connection*>(self);
        if (c->m_on_message)
            c->m_on_message(m->topic, std::string_view(static_cast<const char*>(m->payload),
                                                       static_cast<size_t>(m->payloadlen)));
    }
};

void Connection::Deleter::operator()(mosquitto* m) const { mosquitto_destroy(m); }

std::string Connection::broker() const {
    return m_options.host + ":" + std::to_string(m_options.port) + (m_options.ca_file.empty() ? "" : " (TLS)");
}

std::unique_ptr<Connection> Connection::open(const ClientOptions& options, double timeout_s,
                                             const std::function<bool()>& keep_waiting) {
    init_library();
    auto c = std::make_unique<Connection>(Key{});
    c->m_options = options;
    const std::string where = "mqtt broker " + c->broker();
    c->m_mosq.reset(mosquitto_new(options.client_id.empty() ? nullptr : options.client_id.c_str(),
                                  options.clean_session, c.get()));
    if (!c->m_mosq)
        throw MqttError(where + ": cannot make a client (" + std::string(std::strerror(errno)) + ")");
    mosquitto* m = c->m_mosq.get();
    mosquitto_int_option(m, MOSQ_OPT_PROTOCOL_VERSION, MQTT_PROTOCOL_V311);
    mosquitto_connect_callback_set(m, &Callbacks::on_connect);
    mosquitto_disconnect_callback_set(m, &Callbacks::on_disconnect);
    mosquitto_publish_callback_set(m, &Callbacks::on_publish);
    mosquitto_message_callback_set(m, &Callbacks::on_message);
    const auto check = [&](int rc, const char* step) {
        if (rc != MOSQ_ERR_SUCCESS)
            throw MqttError(where + ": " + step + ": " + what(rc));
    };
    if (options.will)
        check(mosquitto_will_set(m, options.will->topic.c_str(), static_cast<int>(options.will->payload.size()),
                                 options.will->payload.data(), options.will->qos, options.will->retain),
              "last will");
    if (!options.username.empty())
        check(mosquitto_username_pw_set(m, options.username.c_str(),
                                        options.password.empty() ? nullptr : options.password.c_str()),
              "username");
    if (!options.ca_file.empty()) {
        check(mosquitto_tls_set(m, options.ca_file.c_str(), nullptr,
                                options.cert_file.empty() ? nullptr : options.cert_file.c_str(),
                                options.key_file.empty() ? nullptr : options.key_file.c_str(), nullptr),
              "TLS files (ca_file, cert_file, key_file)");
        // The broker's certificate must name the host we asked for.
        check(mosquitto_tls_insecure_set(m, false), "TLS");
    }
    const int keepalive = std::max(5, static_cast<int>(options.keepalive_s + 0.5)); // libmosquitto refuses less
    check(mosquitto_connect_async(m, options.host.c_str(), options.port, keepalive), "connect");
    const auto deadline = std::chrono::steady_clock::now() + std::chrono::duration<double>(timeout_s);
    while (c->m_connack < 0) {
        const int rc = mosquitto_loop(m, 100, 1);
        if (c->m_connack >= 0)
            break;
        if (rc != MOSQ_ERR_SUCCESS)
            throw MqttError(where + ": " + (c->m_error.empty() ? what(rc) : c->m_error));
        if (std::chrono::steady_clock::now() > deadline)
            throw MqttError(where + ": no answer to CONNECT within " + std::to_string(static_cast<int>(timeout_s)) + " s");
        if (keep_waiting && !keep_waiting())
            throw MqttError(where + ": connect abandoned");
    }
    if (!c->m_connected)
        throw MqttError(where + ": " + c->m_error);
    c->m_error.clear();
    return c;
}

Connection::~Connection() = default;

int Connection::publish(const std::string& topic, std::string_view payload, int qos, bool retain) {
    int mid = 0;
    const int rc = mosquitto_publish(m_mosq.get(), &mid, topic.c_str(), static_cast<int>(payload.size()),
                                     payload.data(), qos, retain);
    if (rc != MOSQ_ERR_SUCCESS)
        throw MqttError("mqtt broker " + broker() + ": publish to " + topic + ": " + what(rc));
    return mid;
}

void Connection::subscribe(const std::string& pattern, int qos) {
    const int rc = mosquitto_subscribe(m_mosq.get(), nullptr, pattern.c_str(), qos);
    if (rc != MOSQ_ERR_SUCCESS)
        throw MqttError("mqtt broker " + broker() + ": subscribe to " + pattern + ": " + what(rc));
}

bool Connection::poll(int timeout_ms) {
    if (!m_connected)
        return false;
    const int rc = mosquitto_loop(m_mosq.get(), timeout_ms, 1);
    if (rc != MOSQ_ERR_SUCCESS) {
        m_connected = false;
        if (m_error.empty())
            m_error = "connection lost (" + what(rc) + ")";
    }
    return m_connected;
}

std::vector<int> Connection::take_acked() {
    std::vector<int> out;
    out.swap(m_acked);
    return out;
}

void Connection::close() {
    if (!m_connected)
        return;
    mosquitto_disconnect(m_mosq.get());
    // Let the DISCONNECT leave before the socket closes.
    for (int i = 0; i < 10 && mosquitto_loop(m_mosq.get(), 50, 1) == MOSQ_ERR_SUCCESS; ++i) {
    }
    m_connected = false;
}

} // namespace capwatch::app::mqtt
