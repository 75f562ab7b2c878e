#!/usr/bin/env bash
# Start one PX4 SIH SITL instance (headless quad-X) flying a companion vehicle profile.
#
#   sitl/start.sh [--dir DIR] [--instance N] [--profile P] [--law cap|scale] [--no-esc] [--daemon]
#
# --dir DIR       what sitl/build.sh built (DIR/PX4-Autopilot); default $PX4_SITL_DIR, else ~/px4-sitl
# --instance N    PX4 instance 0-9 (default 0): API link PX4 <- 14580+N, PX4 -> 14540+N; GCS link 18570+N
# --profile P     vehicle profile: a TOML file or a bundled name (default: profiles/s500.toml of this repository)
# --law cap|scale how SIH_MOT_EFFn acts: cap = speed limit (default), scale = weaker motor
# --no-esc        no ESC telemetry (SIH_ESC_EN 0): actuator outputs only, like stock SIH
# --daemon        no pxh shell; send commands with  DIR/PX4-Autopilot/build/px4_sitl_default/bin/px4-<cmd> --instance N
#
# Every start applies the profile's SIH/MPC parameters and the session settings (from
# `companion profile px4-params P --session`) and healthy motors (SIH_MOT_EFF1..4 = 1), whatever the
# instance saved before. Needs `companion` on PATH (the project's venv), or COMPANION="python3 -m companion".
set -euo pipefail

HERE=$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)
MAX_INSTANCE=9 # from 10 on PX4 sends every instance's API link to the same port (14549)

die() { echo "start.sh: $*" >&2; exit 2; }

dir=${PX4_SITL_DIR:-$HOME/px4-sitl}
instance=0
profile=$HERE/../profiles/s500.toml
law=cap
esc=1
daemon=0
while [[ $# -gt 0 ]]; do
	case $1 in
	--dir) [[ $# -ge 2 ]] || die "--dir needs a folder"; dir=$2; shift 2 ;;
	-i | --instance) [[ $# -ge 2 ]] || die "--instance needs a number"; instance=$2; shift 2 ;;
	--profile) [[ $# -ge 2 ]] || die "--profile needs a file or name"; profile=$2; shift 2 ;;
	--law) [[ $# -ge 2 ]] || die "--law needs cap or scale"; law=$2; shift 2 ;;
	--no-esc) esc=0; shift ;;
	--daemon) daemon=1; shift ;;
	-h | --help) sed -n '2,17p' "$0" | sed 's/^# \{0,1\}//'; exit 0 ;;
	*) die "unknown argument '$1' (see --help)" ;;
	esac
done
[[ $instance =~ ^[0-9]+$ && $instance -le $MAX_INSTANCE ]] || die "--instance: '$instance' is not 0-$MAX_INSTANCE"
case $law in
cap) mode=0 ;;
scale) mode=1 ;;
*) die "--law: '$law' is not cap or scale" ;;
esac
build=$dir/PX4-Autopilot/build/px4_sitl_default
[[ -x $build/bin/px4 ]] || die "no PX4 build in $dir (run sitl/build.sh --dir $dir first)"
read -r -a companion <<<"${COMPANION:-companion}"
command -v "${companion[0]}" >/dev/null || die "'${companion[0]}' not found: activate the project's venv or set COMPANION"

# The profile's parameters, as PX4's startup script takes them: PX4_PARAM_NAME=VALUE in the environment.
lines=$("${companion[@]}" profile px4-params "$profile" --session) || die "--profile: cannot use '$profile'"
count=0
while read -r word1 word2 name value; do
	[[ $word1 == param && $word2 == set && -n $name && -n $value ]] || die "unexpected line from px4-params: $word1 $word2 $name"
	export "PX4_PARAM_$name=$value"
	count=$((count + 1))
done <<<"$lines"
for motor in 1 2 3 4; do
	export "PX4_PARAM_SIH_MOT_EFF$motor=1"
done
export PX4_PARAM_SIH_MOT_MODE=$mode PX4_PARAM_SIH_ESC_EN=$esc

run=$dir/instances/$instance
mkdir -p "$run"
echo "PX4 SIH instance $instance in $run: $count parameters from $profile, law $law, ESC telemetry $([[ $esc == 1 ]] && echo on || echo off)"
echo "  API link (companion run --url udpin://0.0.0.0:$((14540 + instance))): PX4 sends to 14540+$instance, listens on $((14580 + instance))"
echo "  GCS link: PX4 listens on $((18570 + instance)); log files in $run/log"
cd "$run"
export PX4_SIM_MODEL=sihsim_quadx PX4_SIMULATOR=sihsim
if [[ $daemon == 1 ]]; then
	exec "$build/bin/px4" -d -i "$instance" "$build/etc"
fi
exec "$build/bin/px4" -i "$instance" "$build/etc"
