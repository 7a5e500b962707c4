#!/bin/sh
# Install what tests/uml needs (User-Mode Linux, insmod, ip/tc), only when something is missing.
exec "$(dirname "$0")/../../tools/apt-ensure" user-mode-linux kmod iproute2 util-linux
