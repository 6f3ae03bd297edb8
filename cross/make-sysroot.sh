#!/usr/bin/env bash
# Builds a Debian 12 arm64 sysroot for cross-compiling capwatch.
#
# Usage: cross/make-sysroot.sh [DIR]        build one (default: build/sysroot-arm64)
#        cross/make-sysroot.sh --fix DIR    only fix up a tree copied from a Jetson
#
# Why mmdebstrap and not multiarch: the arm64 -dev packages cannot all be
# co-installed with the native ones (OpenCV's imgcodecs/videoio conflict), so
# the sysroot is a separate tree. The extract variant runs no maintainer
# scripts (no emulation needed), so this script also does what those scripts
# would have done and the cross linker needs: absolute symlinks made relative
# to the sysroot, and the BLAS/LAPACK alternatives that OpenCV links against.
#
# The mirrors are the host's own apt sources, so no mirror is named here.
set -euo pipefail
here=$(cd "$(dirname "$0")" && pwd)
root=$(cd "$here/.." && pwd)

# Absolute symlinks point into the host once the tree is a sysroot: make
# each relative to the sysroot's own root. Then the update-alternatives
# links that libblas3/liblapack3's postinst would make (OpenCV links them).
fix_tree() {
    local tree=$1
    # mmdebstrap leaves device nodes in dev/. qemu-user (-L sysroot) opens
    # those before the host's, and the tree's ptmx belongs to no devpts
    # instance here (ENODEV): a sysroot needs no devices, so drop them.
    rm -rf "${tree:?}/dev"
    mkdir -p "$tree/dev"
    find "$tree" -type l -lname '/*' -print0 | while IFS= read -r -d '' link; do
        target=$(readlink "$link")
        rel=$(realpath -m --relative-to="$(dirname "$link")" "$tree$target")
        ln -sfn "$rel" "$link"
    done
    local multi="$tree/usr/lib/aarch64-linux-gnu"
    for lib in blas lapack; do
        for so in "lib$lib.so.3" "lib$lib.so"; do
            impl=$(ls -d "$multi"/$lib/"$so" "$multi"/openblas-pthread/"$so" 2>/dev/null | head -n1 || true)
            if [[ -n $impl && ! -e $multi/$so ]]; then
                ln -sfn "$(realpath -m --relative-to="$multi" "$impl")" "$multi/$so"
            fi
        done
    done
}

if [[ ${1:-} == --fix ]]; then
    [[ -d ${2:-} ]] || { echo "usage: $0 --fix DIR" >&2; exit 2; }
    fix_tree "$2"
    echo "fixed up $2"
    exit 0
fi

dir=${1:-$root/build/sysroot-arm64}
suite=${CAPWATCH_SYSROOT_SUITE:-bookworm}
stamp="$dir/.capwatch-sysroot"

# The library packages of the one package list, plus what a C++ sysroot
# needs: libc headers and GCC 11's libstdc++ (the cross compiler is GCC 11).
mapfile -t libs < <(awk '!/^#/ && $2 == "lib" {print $1}' "$root/.ci/packages.txt")
pkgs=(libc6-dev libstdc++-11-dev "${libs[@]}")
want="$suite ${pkgs[*]}"

if [[ -f $stamp && $(cat "$stamp") == "$want" ]]; then
    echo "sysroot $dir is up to date"
    exit 0
fi

sources=()
for f in /etc/apt/sources.list /etc/apt/sources.list.d/*.list /etc/apt/sources.list.d/*.sources; do
    [[ -s $f ]] && grep -qE '^(deb |Types:)' "$f" && grep -qiE 'debian' "$f" && sources+=("$f")
done
if [[ ${#sources[@]} -eq 0 ]]; then
    echo "make-sysroot: no Debian apt sources found on this host" >&2
    exit 1
fi

rm -rf "$dir.tmp"
echo "building arm64 sysroot in $dir (${#pkgs[@]} packages and their dependencies)"
include=$(IFS=,; echo "${pkgs[*]}")
mmdebstrap --quiet --mode=root --variant=extract --architectures=arm64 \
    --include="$include" "$suite" "$dir.tmp" "${sources[@]}"

fix_tree "$dir.tmp"

rm -rf "$dir.tmp/var/cache/apt/archives" "$dir.tmp/var/lib/apt/lists"
rm -rf "$dir"
mv "$dir.tmp" "$dir"
echo "$want" > "$stamp"
echo "sysroot ready: $dir"
