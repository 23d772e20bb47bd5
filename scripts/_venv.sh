# Sourced by scripts/demo and scripts/test: make .venv (pinned requirements + this package) if needed.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
VENV="${KE_VENV:-$ROOT/.venv}"
PYTHON="${PYTHON:-python3}"
stamp="$VENV/.installed-$(cat "$ROOT/requirements.txt" "$ROOT/requirements-test.txt" "$ROOT/setup.py" "$ROOT/package.xml" | sha1sum | cut -c1-12)"
if [ ! -f "$stamp" ]; then
  echo "[setup] creating $VENV (pinned requirements, then this package)"
  "$PYTHON" -m venv "$VENV"
  "$VENV/bin/python" -m pip install --quiet --disable-pip-version-check -r "$ROOT/requirements-test.txt"
  "$VENV/bin/python" -m pip install --quiet --disable-pip-version-check --no-deps "$ROOT"
  rm -f "$VENV"/.installed-* && touch "$stamp"
else
  # The package itself is cheap to refresh, so the console scripts always run the checked-out code.
  "$VENV/bin/python" -m pip install --quiet --disable-pip-version-check --no-deps --force-reinstall "$ROOT"
fi
# DDS never leaves loopback; each invocation gets its own domain so parallel runs cannot cross-talk.
export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
export ROS_DOMAIN_ID="${ROS_DOMAIN_ID:-$(( $$ % 100 + 1 ))}"
export PATH="$VENV/bin:$PATH"
cd "$ROOT"
