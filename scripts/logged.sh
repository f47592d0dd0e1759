#!/bin/sh
# logged.sh LOG COMMAND [ARG...]: append the command line to LOG, then run it (its exit status is
# this script's). make demo runs every stage through it, so that demo_out/REPORT.md can list the
# commands that made each file, in the order they ran.
log=$1
shift
printf '%s\n' "$*" >> "$log"
exec "$@"
