#pragma once
// One MQTT 3.1.1 connection through libmosquitto, owned by one thread.
//
// A Connection never reconnects by itself: when it drops, its owner throws
// it away and makes a new one. So nothing sent on a dead connection lingers
// inside libmosquitto to be sent again behind the owner's back, and what is
// in flight is exactly what the owner handed over and has not seen
// acknowledged. The network runs only inside poll(), on the caller's thread,
// and every callback runs there too.

#include <chrono>
#include <functional>
#include <memory>
#include <optional>
#include <stdexcept>
#include <string>
#include <string_view>
#include <vector>

struct mosquitto;

namespace capwatch::app::mqtt {

struct Will {
    std::string topic, payload;
    int qos = 1;
    bool retain = true;
};

struct ClientOptions {
    std::string host = "127.0.0.1";
    int port = 1883;
    std::string client_id;
    bool clean_session = true;     // false: the broker keeps subscriptions and queued QoS 1 messages
    std::string username, password;
    std::string ca_file, cert_file, key_file; // ca_file set: TLS, the broker's name checked
    double keepalive_s = 30.0;
    std::optional<Will> will;
};

class MqttError : public std::runtime_error {
public:
    using std::runtime_error::runtime_error;
};

class Connection {
public:
    using MessageHandler = std::function<void(const std::string& topic, std::string_view payload)>;

    // Connects and waits for the broker's CONNACK, up to `timeout_s`, while
    // `keep_waiting` says so. Throws MqttError naming the broker and why.
    static std::unique_ptr<Connection> open(const ClientOptions& options, double timeout_s,
                                            const std::function<bool()>& keep_waiting = {});
    ~Connection(); // closes the socket: a connection not closed by close() leaves its will to the broker
    Connection(const Connection&) = delete;
    Connection& operator=(const Connection&) = delete;

    // Queues a message on this connection; returns its packet id (acknowledged
    // later through take_acked() for QoS 1). Throws MqttError.
    int publish(const std::string& topic, std::string_view payload, int qos, bool retain);
    void subscribe(const std::string& pattern, int qos);
    void on_message(MessageHandler handler) { m_on_message = std::move(handler); }
    // Runs the network up to `timeout_ms`: sends, receives, keeps alive.
    // False once the connection is gone (then error() says why).
    bool poll(int timeout_ms);
    // Packet ids the broker acknowledged since the last call.
    std::vector<int> take_acked();
    // A clean DISCONNECT: the broker drops the will.
    void close();
    bool connected() const { return m_connected; }
    const std::string& error() const { return m_error; }
    std::string broker() const;

private:
    struct Key {
        explicit Key() = default;
    };

public:
    explicit Connection(Key) {} // open() only: the key is private

private:
    struct Deleter {
        void operator()(mosquitto* m) const;
    };
    std::unique_ptr<mosquitto, Deleter> m_mosq;
    ClientOptions m_options;
    bool m_connected = false;
    int m_connack = -1;
    std::string m_error;
    std::vector<int> m_acked;
    MessageHandler m_on_message;

    friend struct Callbacks;
};

} // namespace capwatch::app::mqtt
