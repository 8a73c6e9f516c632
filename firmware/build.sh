#!/usr/bin/env bash
# Build the MinSeg firmware with Debian's Arduino AVR toolchain and print flash and RAM use.
#
# usage: firmware/build.sh [--rate HZ] [--baud BAUD] [--out DIR] [mega|uno|simavr ...]
#   targets default to mega and uno; simavr builds DIR/minseg_simavr, the emulator that
#   runs a built ELF (firmware/simavr/minseg_simavr.c); --rate/--baud override the sketch's
#   RATE_HZ/BAUD; DIR (default firmware/build) gets a folder per board and its BOARD.log.
#
# Missing Debian packages are installed with apt-get when running as root: arduino-core-avr
# and arduino-builder (pulling in gcc-avr, avr-libc, binutils-avr) for the boards,
# libsimavr-dev for the emulator.
#
# exit status: 0 built, 1 build failed, 2 usage error, 3 toolchain unavailable
set -euo pipefail

here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
sketch="$here/minseg_imu_stream/minseg_imu_stream.ino"
hardware=/usr/share/arduino/hardware
avr_core="$hardware/arduino/avr"
builder_platform=/usr/share/arduino-builder
arduino_packages=(arduino-core-avr arduino-builder)
simavr_packages=(libsimavr-dev)
apt_timeout_s=600
build_timeout_s=600

rate=''
baud=''
out="$here/build"
targets=()

usage() {
    sed -n '4,7p' "$0" | sed 's/^# \{0,1\}//' >&2
    exit 2
}

while [ $# -gt 0 ]; do
    case "$1" in
        --rate) [ $# -ge 2 ] || usage; rate="$2"; shift 2 ;;
        --baud) [ $# -ge 2 ] || usage; baud="$2"; shift 2 ;;
        --out) [ $# -ge 2 ] || usage; out="$2"; shift 2 ;;
        mega|uno|simavr) targets+=("$1"); shift ;;
        *) usage ;;
    esac
done
[ ${#targets[@]} -gt 0 ] || targets=(mega uno)
for value in "$rate" "$baud"; do
    case "$value" in
        ''|*[!0-9]*) [ -z "$value" ] || usage ;;
    esac
done

arduino_present() {
    command -v arduino-builder >/dev/null && command -v arduino-ctags >/dev/null \
        && command -v avr-gcc >/dev/null && command -v avr-size >/dev/null \
        && [ -f "$avr_core/platform.txt" ] && [ -f /usr/lib/avr/include/avr/io.h ]
}

simavr_present() {
    command -v cc >/dev/null && [ -f /usr/include/simavr/sim_avr.h ] \
        && [ -e "/usr/lib/$(cc -print-multiarch)/libsimavr.so" ]
}

unavailable() {
    echo "toolchain unavailable: $1" >&2
    exit 3
}

# ensure <present-check> <package...>: install the packages unless the check passes.
ensure() {
    local present="$1"
    shift
    "$present" && return
    [ "$(id -u)" -eq 0 ] || unavailable "not root; run: apt-get install $*"
    command -v apt-get >/dev/null || unavailable 'no apt-get on this machine'
    local log
    log="$(mktemp)"
    echo "installing $* with apt-get (log: $log)" >&2
    apt_install() {
        DEBIAN_FRONTEND=noninteractive timeout "$apt_timeout_s" apt-get install -y -qq \
            --no-install-recommends -o DPkg::Lock::Timeout=120 "$@" >>"$log" 2>&1
    }
    if ! apt_install "$@"; then
        timeout "$apt_timeout_s" apt-get update -qq >>"$log" 2>&1 || true
        if ! apt_install "$@"; then
            tail -n 5 "$log" >&2
            unavailable "apt-get install $* failed"
        fi
    fi
    "$present" || unavailable "installed $* but the toolchain is incomplete"
    rm -f "$log"
}

# Print a boards.txt property, the cpu menu's value first, else the board's own.
board_property() {
    local key
    for key in "$menu.$1" "$board.$1"; do
        sed -n "s/^$key=//p" "$avr_core/boards.txt" | grep . && return
    done
}

percent() {
    awk -v used="$1" -v total="$2" 'BEGIN { printf "%.1f", 100 * used / total }'
}

# Debian 12's arduino-core-avr 1.8.7 uses DECIMAL_DIG in WString.cpp, which gcc-avr 5.4's
# <float.h> defines for C99 only (ArduinoCore-avr issue 633): give C++ the compiler's value.
extra_flags='-DDECIMAL_DIG=__DECIMAL_DIG__'
[ -z "$rate" ] || extra_flags+=" -DRATE_HZ=$rate"
[ -z "$baud" ] || extra_flags+=" -DBAUD=$baud"

# build_board <mega|uno>: build the sketch and print its flash and RAM use; 1 on failure.
build_board() {
    board="$1"
    case "$board" in
        mega) fqbn=arduino:avr:mega:cpu=atmega2560; menu=mega.menu.cpu.atmega2560 ;;
        uno) fqbn=arduino:avr:uno; menu=uno ;;
    esac
    mcu="$(board_property build.mcu)"
    flash_max="$(board_property upload.maximum_size)"
    ram_max="$(board_property upload.maximum_data_size)"
    build="$out/$board"
    log="$out/$board.log"  # beside, not inside: arduino-builder empties the build path
    mkdir -p "$build"
    if ! timeout "$build_timeout_s" arduino-builder -compile -verbose -warnings all \
            -ide-version 10819 -hardware "$hardware" -hardware "$builder_platform" \
            -tools /usr/bin -fqbn "$fqbn" -build-path "$build" \
            -prefs "compiler.cpp.extra_flags=$extra_flags" "$sketch" >"$log" 2>&1
    then
        echo "$board ($mcu): build failed, see $log" >&2
        grep -E 'error|Error' "$log" | head -n 20 >&2 || true
        return 1
    fi
    grep -E '(minseg_imu_stream|/sketch/).*warning:' "$log" >&2 || true
    read -r text data bss < <(avr-size -A "$build/minseg_imu_stream.ino.elf" | awk '
        $1 == ".text" { t = $2 } $1 == ".data" { d = $2 } $1 == ".bss" { b = $2 }
        END { print t + 0, d + 0, b + 0 }')
    flash=$((text + data))
    ram=$((data + bss))
    echo "$board ($mcu): flash $flash/$flash_max bytes ($(percent "$flash" "$flash_max")%)," \
        "RAM $ram/$ram_max bytes ($(percent "$ram" "$ram_max")%)," \
        "hex $build/minseg_imu_stream.ino.hex"
}

build_simavr() {
    local program="$out/minseg_simavr"
    mkdir -p "$out"
    if ! cc -std=c99 -O2 -Wall -Wextra -Wconversion -Werror -isystem /usr/include/simavr \
            "$here/simavr/minseg_simavr.c" -o "$program" -lsimavr; then
        echo 'simavr: emulator build failed' >&2
        return 1
    fi
    echo "simavr: emulator $program"
}

for target in "${targets[@]}"; do
    case "$target" in
        simavr) ensure simavr_present "${simavr_packages[@]}" ;;
        *) ensure arduino_present "${arduino_packages[@]}" ;;
    esac
done

status=0
for target in "${targets[@]}"; do
    case "$target" in
        simavr) build_simavr || status=1 ;;
        *) build_board "$target" || status=1 ;;
    esac
done
exit "$status"
