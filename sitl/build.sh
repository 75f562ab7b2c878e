#!/usr/bin/env bash
# Build PX4 v1.16.0 SITL with the project's SIH patch (motor degradation + ESC telemetry).
#
#   sitl/build.sh [--dir DIR] [--px4 URL|PATH] [--mirrors DIR]
#
# --dir DIR      where the PX4 tree (DIR/PX4-Autopilot) and its build venv (DIR/venv) go;
#                default $PX4_SITL_DIR, else ~/px4-sitl. Running it again reuses what is there.
# --px4 SRC      PX4-Autopilot to clone (URL or local git repository); default $PX4_REPO, else
#                https://github.com/PX4/PX4-Autopilot.git (or PX4+PX4-Autopilot in --mirrors).
# --mirrors DIR  local git mirrors for the submodules, named OWNER+NAME as on GitHub (a repository, or a
#                folder holding one in repo/), e.g. DIR/mavlink+mavlink; default $PX4_MIRRORS. Submodules
#                without a mirror are cloned from their public address.
#
# Needs git, cmake, ninja, a C++ compiler and python3 with venv. 10-30 min (9 min on 2 cores here).
set -euo pipefail

PX4_TAG=v1.16.0
PUBLIC_PX4=https://github.com/PX4/PX4-Autopilot.git
HERE=$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)
PATCH=$HERE/sih-degradation.patch
# Submodules px4_sitl_default needs once the modules below are disabled (nested ones follow).
SUBMODULES=(src/modules/mavlink/mavlink src/lib/events/libevents src/drivers/gps/devices src/lib/heatshrink/heatshrink)
# Modules headless SIH does not need, switched off in boards/px4/sitl/default.px4board:
#   GYRO_FFT: its CMSIS DSP sources are large files some mirrors do not carry (the build then fails);
#   SIMULATION_GZ_*: Gazebo bridge, messages and plugins; UXRCE_DDS_CLIENT: the ROS 2 bridge and its
#   own submodule. SIH runs inside PX4 and uses none of them.
DISABLED=(MODULES_GYRO_FFT MODULES_SIMULATION_GZ_BRIDGE MODULES_SIMULATION_GZ_MSGS MODULES_SIMULATION_GZ_PLUGINS
	MODULES_UXRCE_DDS_CLIENT)
# Files a partial mirror may lack without harm: documentation assets, test data, the disabled FFT module.
MAY_BE_MISSING='^(docs/|src/modules/gyro_fft/)|(^|/)([Tt]ests?|[Tt]est[Dd]ata)/'

die() { echo "build.sh: $*" >&2; exit 2; }
step() { echo "==> $*"; }

dir=${PX4_SITL_DIR:-$HOME/px4-sitl}
px4=${PX4_REPO:-}
mirrors=${PX4_MIRRORS:-}
while [[ $# -gt 0 ]]; do
	case $1 in
	--dir) [[ $# -ge 2 ]] || die "--dir needs a folder"; dir=$2; shift 2 ;;
	--px4) [[ $# -ge 2 ]] || die "--px4 needs a URL or path"; px4=$2; shift 2 ;;
	--mirrors) [[ $# -ge 2 ]] || die "--mirrors needs a folder"; mirrors=$2; shift 2 ;;
	-h | --help) sed -n '2,15p' "$0" | sed 's/^# \{0,1\}//'; exit 0 ;;
	*) die "unknown argument '$1' (see --help)" ;;
	esac
done
[[ -z $mirrors || -d $mirrors ]] || die "--mirrors: '$mirrors' is not a folder"
[[ -f $PATCH ]] || die "$PATCH is missing"
for tool in git cmake ninja c++ python3; do
	command -v "$tool" >/dev/null || die "'$tool' not found; install it first (see sitl/README.md)"
done
mkdir -p "$dir"
dir=$(cd "$dir" && pwd)
src=$dir/PX4-Autopilot

# Local mirror of a GitHub URL (https://github.com/OWNER/NAME[.git]), or nothing. Names match without
# regard to case (.gitmodules spells some owners in lower case).
mirror_of() {
	[[ -n $mirrors ]] || return 0
	local path=${1%/} owner name found candidate
	path=${path%.git}
	name=${path##*/}
	path=${path%/*}
	owner=${path##*/}
	while read -r found; do
		for candidate in "$found/repo" "$found"; do
			if [[ -d $candidate/.git || $(git -C "$candidate" rev-parse --is-bare-repository 2>/dev/null) == true ]]; then
				(cd "$candidate" && pwd)
				return 0
			fi
		done
	done < <(find "$mirrors/" -mindepth 1 -maxdepth 1 \( -iname "$owner+$name" -o -iname "$owner+$name.git" \))
}

# Check out REF in REPO even when a partial mirror lacks some blobs, then refuse if a needed file is missing.
checkout_tolerant() {
	local repo=$1 ref=$2 missing
	git -C "$repo" checkout --quiet --detach "$ref" 2>>"$dir/checkout.log" || true
	[[ $(git -C "$repo" rev-parse HEAD) == $(git -C "$repo" rev-parse "$ref^{commit}") ]] ||
		die "cannot check out $ref in $repo (see $dir/checkout.log)"
	missing=$(git -C "$repo" ls-files --deleted)
	[[ -n $missing ]] || return 0
	if grep -Evq "$MAY_BE_MISSING" <<<"$missing"; then
		die "$repo lacks files the build needs: $(grep -Ev "$MAY_BE_MISSING" <<<"$missing" | head -5 | tr '\n' ' ')"
	fi
	echo "    ($(wc -l <<<"$missing") documentation/test files absent from the source, not needed)"
}

# Initialise the submodule at PATH of the repository REPO from its mirror when there is one, then its own.
init_submodule() {
	local repo=$1 path=$2 name url local_url='' nested
	name=$(git -C "$repo" config -f .gitmodules --get-regexp '^submodule\..*\.path$' |
		awk -v p="$path" '$2 == p { sub(/^submodule\./, "", $1); sub(/\.path$/, "", $1); print $1 }')
	[[ -n $name ]] || die "$repo has no submodule at $path"
	url=$(git -C "$repo" config -f .gitmodules "submodule.$name.url")
	if [[ -e $repo/$path/.git ]]; then
		echo "    $path (present)"
	else
		git -C "$repo" submodule init -- "$path" >/dev/null
		local_url=$(mirror_of "$url")
		if [[ -n $local_url ]]; then
			git -C "$repo" config "submodule.$name.url" "$local_url"
			echo "    $path <- $local_url"
		else
			echo "    $path <- $url"
		fi
		if ! git -C "$repo" -c protocol.file.allow=always submodule update --quiet -- "$path" 2>>"$dir/checkout.log"; then
			[[ -e $repo/$path/.git ]] || die "cannot fetch submodule $path from ${local_url:-$url} (see $dir/checkout.log)"
			checkout_tolerant "$repo/$path" "$(git -C "$repo" rev-parse "HEAD:$path")"
		fi
	fi
	if [[ -f $repo/$path/.gitmodules ]]; then
		while read -r nested; do
			init_submodule "$repo/$path" "$nested"
		done < <(git -C "$repo/$path" config -f .gitmodules --get-regexp '^submodule\..*\.path$' | awk '{ print $2 }')
	fi
}

# 1. PX4 at the tag
if [[ ! -d $src/.git ]]; then
	if [[ -z $px4 ]]; then
		px4=$(mirror_of "$PUBLIC_PX4")
		px4=${px4:-$PUBLIC_PX4}
	fi
	[[ ! -e $src ]] || die "$src exists but is no git repository; remove it"
	step "cloning PX4 $PX4_TAG from $px4 into $src"
	if [[ -d $px4 ]]; then
		git clone --quiet --no-checkout "$px4" "$src"
	else
		git clone --quiet --no-checkout --depth 1 --branch "$PX4_TAG" "$px4" "$src"
	fi
	checkout_tolerant "$src" "$PX4_TAG"
fi
[[ $(git -C "$src" rev-parse HEAD) == $(git -C "$src" rev-parse "$PX4_TAG^{commit}") ]] ||
	die "$src is not at $PX4_TAG; remove it or choose another --dir"

# 2. submodules
step "submodules"
for path in "${SUBMODULES[@]}"; do
	init_submodule "$src" "$path"
done

# 3. the SIH patch, on the module as the tag has it (so that a newer patch replaces an older one)
step "applying $(basename "$PATCH") to src/modules/simulation/simulator_sih"
git -C "$src" checkout --quiet "$PX4_TAG" -- src/modules/simulation/simulator_sih
git -C "$src" apply "$PATCH" || die "the patch does not apply to $src"

# 4. modules headless SIH does not need
board=$src/boards/px4/sitl/default.px4board
for opt in "${DISABLED[@]}"; do
	sed -i "s/^CONFIG_$opt=y$/CONFIG_$opt=n/" "$board"
done
step "disabled in $(basename "$board"): ${DISABLED[*]}"

# 5. build venv with PX4's Python requirements
venv=$dir/venv
reqs=$src/Tools/setup/requirements.txt
stamp=$venv/.px4-requirements
if ! cmp -s "$reqs" "$stamp" 2>/dev/null; then
	step "build venv $venv (PX4's Tools/setup/requirements.txt)"
	python3 -m venv "$venv"
	"$venv/bin/python" -m pip install --quiet --upgrade pip
	"$venv/bin/python" -m pip install --quiet -r "$reqs"
	cp "$reqs" "$stamp"
fi

# 6. build
step "make px4_sitl_default (progress: tail -f $dir/build.log)"
if ! (
	cd "$src"
	export PATH=$venv/bin:$PATH
	export GIT_SUBMODULES_ARE_EVIL=1 # everything needed is checked out above; never fetch during the build
	make px4_sitl_default
) >"$dir/build.log" 2>&1; then
	tail -n 25 "$dir/build.log" >&2
	die "the build failed; see $dir/build.log"
fi
bin=$src/build/px4_sitl_default/bin/px4
[[ -x $bin ]] || die "the build finished without $bin; see $dir/build.log"
echo "built: $bin"
echo "next:  sitl/start.sh --dir $dir --profile profiles/s500.toml"
