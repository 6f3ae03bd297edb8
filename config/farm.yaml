# capwatch on the farm server: `capwatch farm ingest` (systemd unit
# capwatch-farm.service) and `capwatch farm plan | rooms | history`.
# Install as /etc/capwatch/farm.yaml.

mqtt:                          # the broker every room publishes to
  host: 127.0.0.1              # off this machine: set ca_file (TLS), or allow_plaintext: true
  port: 1883
  client_id: capwatch-farm     # fixed: the broker keeps this session's messages while the ingester is away
  topic_prefix: capwatch
  username: ""
  password_file: ""            # e.g. /etc/capwatch/farm.password
  ca_file: ""
  keepalive_s: 30

farm:
  postgres: "dbname=capwatch"  # libpq connection string; empty: the PG* environment
  stale_after_min: 30          # a room silent this long needs attention
