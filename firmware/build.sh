#!/usr/bin/env bash
# Build the MinSeg firmware with Debian's Arduino AVR toolchain and print flash and RAM use.
#
# usage: firmware/build.sh [--rate HZ] [--baud BAUD] [--out DIR] [mega|uno ...]
#   boards default to both; --rate/--baud override the sketch's RATE_HZ/BAUD defaults;
#   DIR (default firmware/build) gets one build folder per board (with the .hex) and its BOARD.log.
#
# The toolchain (Debian packages arduino-core-avr and arduino-builder, which pull in gcc-avr,
# avr-libc and binutils-avr) is installed with apt-get when missing, if running as root.
#
# exit status: 0 built, 1 build failed, 2 usage error, 3 toolchain unavailable
set -euo pipefail

here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
sketch="$here/minseg_imu_stream/minseg_imu_stream.ino"
hardware=/usr/share/arduino/hardware
avr_core="$hardware/arduino/avr"
builder_platform=/usr/share/arduino-builder
packages=(arduino-core-avr arduino-builder)
apt_timeout_s=600
build_timeout_s=600

rate=''
baud=''
out="$here/build"
boards=()

usage() {
    sed -n '4,6p' "$0" | sed 's/^# \{0,1\}//' >&2
    exit 2
}

while [ $# -gt 0 ]; do
    case "$1" in
        --rate) [ $# -ge 2 ] || usage; rate="$2"; shift 2 ;;
        --baud) [ $# -ge 2 ] || usage; baud="$2"; shift 2 ;;
        --out) [ $# -ge 2 ] || usage; out="$2"; shift 2 ;;
        mega|uno) boards+=("$1"); shift ;;
        *) usage ;;
    esac
done
[ ${#boards[@]} -gt 0 ] || boards=(mega uno)
for value in "$rate" "$baud"; do
    case "$value" in
        ''|*[!0-9]*) [ -z "$value" ] || usage ;;
    esac
done

toolchain_present() {
    command -v arduino-builder >/dev/null && command -v arduino-ctags >/dev/null \
        && command -v avr-gcc >/dev/null && command -v avr-size >/dev/null \
        && [ -f "$avr_core/platform.txt" ] && [ -f /usr/lib/avr/include/avr/io.h ]
}

unavailable() {
    echo "toolchain unavailable: $1" >&2
    exit 3
}

install_toolchain() {
    [ "$(id -u)" -eq 0 ] || unavailable "not root; run: apt-get install ${packages[*]}"
    command -v apt-get >/dev/null || unavailable 'no apt-get on this machine'
    local log
    log="$(mktemp)"
    echo "installing ${packages[*]} with apt-get (log: $log)" >&2
    export DEBIAN_FRONTEND=noninteractive
    apt_install() {
        timeout "$apt_timeout_s" apt-get install -y -qq --no-install-recommends \
            -o DPkg::Lock::Timeout=120 "${packages[@]}" >>"$log" 2>&1
    }
    if ! apt_install; then
        timeout "$apt_timeout_s" apt-get update -qq >>"$log" 2>&1 || true
        if ! apt_install; then
            tail -n 5 "$log" >&2
            unavailable "apt-get install ${packages[*]} failed"
        fi
    fi
    toolchain_present || unavailable "installed ${packages[*]} but the toolchain is incomplete"
    rm -f "$log"
}

toolchain_present || install_toolchain

# Debian 12's arduino-core-avr 1.8.7 uses DECIMAL_DIG in WString.cpp, which gcc-avr 5.4's
# <float.h> defines for C99 only (ArduinoCore-avr issue 633): give C++ the compiler's value.
extra_flags='-DDECIMAL_DIG=__DECIMAL_DIG__'
[ -z "$rate" ] || extra_flags+=" -DRATE_HZ=$rate"
[ -z "$baud" ] || extra_flags+=" -DBAUD=$baud"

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

status=0
for board in "${boards[@]}"; do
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
        status=1
        continue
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
done
exit "$status"
