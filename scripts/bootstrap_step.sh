# Sourced by scripts/bootstrap.sh (and its test): the one-line-per-step runner; LOG must be set.

# step MESSAGE CMD...: print one line, run CMD with its output appended to $LOG; on failure show
# the log's tail and stop.
step() {
    local message="$1"
    shift
    echo "bootstrap: $message"
    mkdir -p "$(dirname "$LOG")"
    printf '\n== %s: %s\n' "$(date -u '+%Y-%m-%d %H:%M:%S')" "$message" >>"$LOG"
    if ! "$@" >>"$LOG" 2>&1; then
        echo "bootstrap: failed: $message; the last lines of $LOG:" >&2
        tail -n 30 "$LOG" >&2
        exit 1
    fi
}
