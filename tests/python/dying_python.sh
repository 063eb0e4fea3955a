#!/bin/sh
# A Python for the gym bridge that stops answering after MBRL_TEST_BRIDGE_LINES requests:
# the bridge sees its input end and exits, as a crashed environment process would. (stdbuf
# keeps head from holding requests back in its output buffer.)
stdbuf -oL head -n "$MBRL_TEST_BRIDGE_LINES" | "$MBRL_TEST_REAL_PYTHON" "$@"
