#!/usr/bin/env bash
# The long fuzzing run (CI runs a bounded one: tests/service/test_service_fuzz.py, 40 cases
# an operation). Two parts, both against the service's own OpenAPI document:
#   1. the same pytest module with SPECTATOR_FUZZ_EXAMPLES cases an operation (default 2000):
#      in-process, half the cases on served models and live sessions;
#   2. the schemathesis CLI against a real `spectator serve` (uvicorn, shipped checkpoints,
#      127.0.0.1, a free port) for FUZZ_SECONDS (default 600): examples, coverage (boundary
#      values), fuzzing and stateful phases (sequences along the document's links), every check but positive_data_acceptance (a random model
#      name is a 404, not a rejection of valid input).
# Run from anywhere, inside the project's virtual environment: scripts/fuzz_long.sh
set -euo pipefail
cd "$(dirname "$0")/.."

examples="${SPECTATOR_FUZZ_EXAMPLES:-2000}"
seconds="${FUZZ_SECONDS:-600}"
work="$(mktemp -d)"

printf '\n==> part 1: pytest, %s cases an operation\n' "$examples"
SPECTATOR_FUZZ_EXAMPLES="$examples" python -m pytest tests/service/test_service_fuzz.py \
    -p no:randomly -o timeout=0 -q

port="$(python -c 'import socket; s = socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])')"
printf '\n==> part 2: schemathesis CLI against spectator serve on 127.0.0.1:%s, %s s\n' "$port" "$seconds"
SPECTATOR_LABEL_STORE="sqlite:///$work/labels.sqlite" SPECTATOR_LOG_LEVEL=warning \
    python -m spectator.cli serve --port "$port" > "$work/server.log" 2>&1 &
server=$!
trap 'kill "$server" 2>/dev/null || true; wait "$server" 2>/dev/null || true; rm -rf "$work"' EXIT
for _ in $(seq 600); do
    python -c "import httpx, sys; sys.exit(httpx.get('http://127.0.0.1:$port/readyz').status_code != 200)" \
        2>/dev/null && break
    sleep 0.1
done
# From the scratch folder: the CLI keeps a cache in the working directory.
(cd "$work" && schemathesis run "http://127.0.0.1:$port/openapi.json" \
    --checks all --exclude-checks positive_data_acceptance \
    --phases examples,coverage,fuzzing,stateful --mode all --max-time "$seconds" --workers 2 \
    --seed 0 --report junit --report-dir "$work/report")
if grep -q "Traceback\|internal-error" "$work/server.log"; then
    echo "the server logged an unexpected error:" >&2
    grep -B2 -A20 "Traceback" "$work/server.log" >&2
    exit 1
fi
echo "no 5xx, every answer as documented"
