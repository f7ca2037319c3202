#!/usr/bin/env bash
# Schemathesis over every route of a `datagen serve --no-render` server on loopback (jobs are
# accepted, stored, scheduled and cancelled; rendering is a recorded no-op), all phases,
# all checks. Usage: scripts/fuzz_service.sh [MAX_EXAMPLES] [EXTRA schemathesis args...]
# Prints schemathesis' summary; the server log is checked for tracebacks.
set -uo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-.venv/bin/python}
ST=${SCHEMATHESIS:-$(dirname "$PY")/schemathesis}
ST=$(realpath "$ST")  # it runs from a scratch folder below
N=${1:-200}; shift || true
work=$(mktemp -d)
mkdir -p "$work/allowed" && echo "not a model" > "$work/allowed/model.npz"
"$PY" -m datagen serve --port 0 --data-root "$work/data" --no-render --max-running 1 --max-queued 100000 \
    --max-samples 50 --checkpoint-dir "$work/allowed" >"$work/out" 2>"$work/log" &
pid=$!
for _ in $(seq 100); do grep -q "listening on" "$work/out" 2>/dev/null && break; sleep 0.2; done
url=$(awk '/listening on/ {print $NF}' "$work/out")
token=$(cat "$work/data/.datagen-service/token")
(cd "$work" && "$ST" run "$url/openapi.json" --max-examples "$N" --no-color --checks all \
    --phases examples,coverage,fuzzing,stateful -H "Authorization: Bearer $token" \
    --request-timeout 10 --seed 14 --workers "${WORKERS:-2}" "$@")
rc=$?
kill -TERM $pid; wait $pid
if grep -q Traceback "$work/log"; then echo "server log holds a traceback: $work/log"; rc=3; fi
echo "schemathesis exit $rc; server log $work/log"
exit $rc
