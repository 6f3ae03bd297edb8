#!/usr/bin/env bash
# `cmake --install` puts every file where a Debian system expects it, and
# `cpack` builds a .deb that declares its library packages, keeps the
# config as a conffile and sets the service up in postinst.
set -euo pipefail
build=$1
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
DESTDIR=$work/root cmake --install "$build" --prefix /usr > /dev/null
for f in usr/bin/capwatch usr/bin/capwatchd usr/lib/systemd/system/capwatchd.service \
         usr/lib/udev/rules.d/99-capwatch.rules usr/lib/sysusers.d/capwatch.conf \
         usr/lib/tmpfiles.d/capwatch.conf etc/capwatch/capwatch.yaml \
         usr/lib/systemd/system/capwatch-farm.service etc/capwatch/farm.yaml; do
    [[ -f $work/root/$f ]] || { echo "cmake --install left out $f"; exit 1; }
done
# The installed config is a valid one.
"$work/root/usr/bin/capwatchd" --config "$work/root/etc/capwatch/capwatch.yaml" --check-config > /dev/null
(cd "$work" && cpack -G DEB -B "$work/pkg" --config "$build/CPackConfig.cmake" > "$work/cpack.log" 2>&1) ||
    { cat "$work/cpack.log"; exit 1; }
deb=$(ls "$work"/pkg/capwatch_*.deb)
depends=$(dpkg-deb -f "$deb" Depends)
for lib in libopencv-core libsqlite3 libgpiod libusb-1.0 libsystemd libyaml-cpp libmosquitto libpq; do
    grep -q "$lib" <<< "$depends" || { echo "Depends lacks $lib: $depends"; exit 1; }
done
listing=$(dpkg-deb -c "$deb")
grep -q './usr/bin/capwatchd$' <<< "$listing"
grep -q './usr/lib/systemd/system/capwatchd.service$' <<< "$listing"
dpkg-deb -e "$deb" "$work/control"
grep -qx '/etc/capwatch/capwatch.yaml' "$work/control/conffiles"
grep -qx '/etc/capwatch/farm.yaml' "$work/control/conffiles"
grep -q 'systemd-sysusers' "$work/control/postinst"
echo "package $(basename "$deb") checked"
