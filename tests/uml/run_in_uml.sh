#!/bin/bash
# Run one command inside User-Mode Linux, where real SocketCAN (vcan, netem) exists even though
# the host kernel has none. The guest sees the host's file system (hostfs), so the command runs
# in this repo with its venv, as root, with the CAN modules loaded (see guest.sh).
#
#   tests/uml/run_in_uml.sh [-t TIMEOUT_S] [-C DIR] [-k] [--] COMMAND [ARG...]
#
#   -t  kill the guest after this many seconds (default 300); exit status 124 then
#   -C  directory to run the command in (default: the current one)
#   -k  keep the job directory (console.log, output) and print its path
#
# Prints the command's output and exits with its exit status. Exit status 3 means the guest
# never reported one (it did not boot, or the command hung and was killed); the tail of the
# UML console log is printed then.
set -u

here=$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)
timeout_s=300
cwd=$PWD
keep=0
while getopts "t:C:kh" opt; do
    case $opt in
        t) timeout_s=$OPTARG ;;
        C) cwd=$(cd "$OPTARG" && pwd) || exit 2 ;;
        k) keep=1 ;;
        *) sed -n '2,15s/^# \{0,1\}//p' "$0"; exit 2 ;;
    esac
done
shift $((OPTIND - 1))
if (($# == 0)); then
    echo "run_in_uml.sh: no command given (see -h)" >&2
    exit 2
fi

uml=$(command -v linux.uml || true)
if [[ -z $uml || ! -d /usr/lib/uml/modules ]] || ! command -v insmod >/dev/null \
    || ! command -v ip >/dev/null || ! command -v tc >/dev/null \
    || ! command -v setsid >/dev/null; then
    echo "run_in_uml.sh: User-Mode Linux is not installed: install the Debian packages" \
        "user-mode-linux kmod iproute2 util-linux (tests/uml/install_deps.sh does it)" >&2
    exit 3
fi

# UML 6.1 cannot restore FPU state on hosts with a large XSAVE area (AVX-512, AMX): build the
# small LD_PRELOAD fix once per source version (see xstate_shim.c).
preload=
shim_src=$here/xstate_shim.c
cache=${XDG_CACHE_HOME:-${HOME:-/tmp}/.cache}/dip-rig-uml
shim=$cache/xstate_shim-$(sha1sum "$shim_src" | cut -c1-12).so
if [[ ! -f $shim ]] && command -v gcc >/dev/null; then
    mkdir -p "$cache" && gcc -O2 -shared -fPIC -o "$shim.$$" "$shim_src" && mv "$shim.$$" "$shim"
fi
if [[ -f $shim ]]; then
    preload=$shim
else
    echo "run_in_uml.sh: warning: no gcc to build $shim_src; UML may fail on AVX-512 hosts" >&2
fi

job_dir=$(mktemp -d "${TMPDIR:-/tmp}/dip-rig-uml.XXXXXX") || exit 3
if [[ ! $job_dir =~ ^[A-Za-z0-9_./-]+$ ]]; then
    # It travels on the kernel command line, which UML splits at spaces.
    echo "run_in_uml.sh: job directory '$job_dir' has unsafe characters; set TMPDIR" >&2
    rm -rf "$job_dir"
    exit 3
fi

# The command travels in a file, quoted by bash itself, never on the kernel command line.
venv=${VIRTUAL_ENV:-}
[[ -z $venv && -x $cwd/.venv/bin/python ]] && venv=$cwd/.venv
{
    printf 'JOB_CWD=%q\n' "$cwd"
    printf 'JOB_VENV=%q\n' "$venv"
    printf 'JOB_ARGV=('
    printf '%q ' "$@"
    printf ')\n'
} >"$job_dir/job"

uml_pid=
watchdog=
cleanup() {
    # (the process alone if setsid had not made its group yet)
    [[ -n $uml_pid ]] && { kill -KILL -- "-$uml_pid" 2>/dev/null || kill -KILL "$uml_pid"; } \
        2>/dev/null
    [[ -n $watchdog ]] && kill -- "-$watchdog" 2>/dev/null
    if ((keep)); then
        echo "run_in_uml.sh: job directory kept: $job_dir" >&2
    else
        rm -rf "$job_dir"
    fi
}
trap cleanup EXIT
trap 'exit 130' INT
trap 'exit 143' TERM

# setsid puts linux.uml and its helper processes in a session (and process group) of their
# own, so the watchdog (and cleanup) can kill all of them at once.
# The guest runs the rig in real time on one CPU: a host busy with other work starved it into
# 100+ ms stalls (the pendulum fell), so it gets the CPU first. Only root may raise priority.
# DIP_RIG_UML_PRIORITY: nice (the default, nice -15), rt (SCHED_RR 10: measured far worse,
# loop delays of 0.5-1 s: the guest's ptrace round trips starve under a real-time policy),
# none. Where the kernel groups processes by session for the scheduler (autogroup, on by
# default in Debian's), a nice value counts only inside the session: two CPU-bound processes
# of another session got the CPU half the time, and the rig's loop woke 8-14 ms late, 4 runs
# of 4 stopped. So the guest's session gets the same nice value as a group.
priority=()
group_nice=
if ((EUID == 0)); then
    case ${DIP_RIG_UML_PRIORITY:-nice} in
        rt) priority=(chrt --rr 10) ;;
        nice) priority=(nice -n -15); group_nice=-15 ;;
        none) ;;
    esac
fi
t0=$EPOCHREALTIME
LD_PRELOAD=$preload setsid "${priority[@]}" "$uml" mem=1024M root=/dev/root rootfstype=hostfs \
    rootflags=/ rw init="$here/guest.sh" con=null con0=fd:0,fd:1 \
    uml_dir="$job_dir" umid=dip-rig DIP_RIG_UML_JOB="$job_dir" \
    </dev/null >"$job_dir/console.log" 2>&1 &
uml_pid=$!
if [[ -n $group_nice && -e /proc/$uml_pid/autogroup ]]; then
    # once setsid has made the session (before that the file is the caller's session's)
    for _ in {1..200}; do
        read -r -a stat 2>/dev/null <"/proc/$uml_pid/stat" || break
        [[ ${stat[5]} == "$uml_pid" ]] && break
        sleep 0.005
    done
    if [[ ${stat[5]:-} != "$uml_pid" ]] \
            || ! echo "$group_nice" 2>/dev/null >"/proc/$uml_pid/autogroup"; then
        echo "run_in_uml.sh: could not set the guest session's nice value" >&2
    fi
fi
set -m  # the watchdog in a process group of its own, for cleanup
(sleep "$timeout_s" && touch "$job_dir/timed_out" && kill -KILL -- "-$uml_pid") \
    >/dev/null 2>&1 &
watchdog=$!
set +m
wait "$uml_pid" 2>/dev/null  # no "Killed" line from bash when the watchdog fired
uml_pid=
t1=$EPOCHREALTIME

[[ -f $job_dir/output ]] && cat "$job_dir/output"
if [[ -f $job_dir/rc ]]; then
    rc=$(<"$job_dir/rc")
    started=$(<"$job_dir/started")
    # Guest and host read the same clock, so "booted" is the boot time as the command saw it.
    awk -v t0="$t0" -v ts="$started" -v t1="$t1" -v rc="$rc" 'BEGIN {
        printf "run_in_uml.sh: guest booted in %.2f s, ran %.2f s in all; exit status %s\n",
            ts - t0, t1 - t0, rc }' >&2
    exit "$rc"
fi
if [[ -f $job_dir/timed_out ]]; then
    echo "run_in_uml.sh: killed the guest after $timeout_s s (timeout)" >&2
    rc=124
else
    echo "run_in_uml.sh: the guest reported no exit status; UML console log ends:" >&2
    rc=3
fi
tail -n 30 "$job_dir/console.log" >&2
exit "$rc"
