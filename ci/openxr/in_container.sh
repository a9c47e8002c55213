#!/usr/bin/env bash
# Inside the OpenXR test image (ci/openxr_test.sh runs it): install the project from the
# read-only mount /src into the image's venv (no dependencies: they are in the image), then run
# the checks with logs and the recording in /out.
set -euo pipefail
t0=$(date +%s.%N)
rm -rf /tmp/src && mkdir -p /tmp/src
cp -r /src/pyproject.toml /src/README.md /src/common /src/services /tmp/src/
PYTHONWARNINGS="ignore:Editable installation" pip install -q --no-deps --no-build-isolation \
  --disable-pip-version-check /tmp/src >/out/pip-install.log 2>&1 ||
  { tail -n 20 /out/pip-install.log; exit 1; }
printf '[openxr-test]   ... project installed in the image (%s s)\n' \
  "$(awk -v a="$t0" -v b="$(date +%s.%N)" 'BEGIN { printf "%.1f", b - a }')"
cd /src/ci/openxr
# Monado's client library and the OpenXR loader print to stderr (IPC errors while the service
# is stopped on purpose, instance creation logs): kept in a file, its tail shown on failure.
rc=0
python3 openxr_check.py --out /out 2>/out/check-stderr.log || rc=$?
if ((rc != 0)); then
  echo "[openxr-test] stderr of the checks (last 15 lines of check-stderr.log):"
  grep -v '^\s*$' /out/check-stderr.log | tail -n 15 | sed 's/^/    /'
fi
exit "$rc"
