#!/usr/bin/env bash
# Build both images, run the main job in the runtime image and a compose stack to the end, and read both
# recordings on the host with `implant-bag report`; prints the image sizes and the times.
#
#   scripts/container-check.sh                # docker or podman, FROM python:3.11-bookworm
#   scripts/container-check.sh --local-base   # no image registry: a Debian 12 root made with debootstrap as BASE
#
# Environment: ENGINE (podman | docker; default: podman if installed), BASE (the base image), WHEELS (a folder of
# wheels the build may use, mounted read-only: e.g. a CPU torch wheel, as PyPI's x86_64 torch is the CUDA build),
# STEPS (episode length of both runs; default 1000, the main job's), WORK (scratch folder; default a new temp dir),
# NEED_GB (free space asked of the engine's storage and temp folder before building; default 8).
# Each build replaces the image its tag named before, so repeated checks do not fill the disk.
# Where podman's default runtime and ulimits are refused (some sandboxes), the script switches to runc without
# default ulimits by itself.
set -euo pipefail
cd "$(dirname "$0")/.."
repo=$(pwd)

local_base=0
for arg in "$@"; do
  case "$arg" in
    --local-base) local_base=1 ;;
    -h|--help) sed -n '2,14p' "$0" | sed 's/^# \{0,1\}//'; exit 0 ;;
    *) echo "container-check: unknown option $arg" >&2; exit 2 ;;
  esac
done

ENGINE=${ENGINE:-$(command -v podman >/dev/null && echo podman || echo docker)}
command -v "$ENGINE" >/dev/null || { echo "container-check: neither podman nor docker is installed" >&2; exit 2; }
STEPS=${STEPS:-1000}
WORK=${WORK:-$(mktemp -d /tmp/implant-container-check.XXXXXX)}
mkdir -p "$WORK"
DOMAIN_ID=${DOMAIN_ID:-$(.venv/bin/python -c "from implant_ros.domain import reserve_domain_id; print(reserve_domain_id())" 2>/dev/null || echo 77)}
say() { printf '\n== %s\n' "$*"; }
elapsed() { echo $(( $(date +%s) - $1 )); }

# podman where crun or the default ulimits are refused: runc and no default ulimits.
if [ "$ENGINE" = podman ] && [ -z "${CONTAINERS_CONF:-}" ]; then
  if ! podman run --rm "${BASE:-docker.io/library/busybox}" true >/dev/null 2>&1 && command -v runc >/dev/null; then
    printf '[containers]\ndefault_ulimits = []\n\n[engine]\nruntime = "%s"\n' "$(command -v runc)" > "$WORK/containers.conf"
    export CONTAINERS_CONF="$WORK/containers.conf"
    echo "container-check: podman runs with runc and no default ulimits ($CONTAINERS_CONF)"
  fi
fi

if [ "$local_base" = 1 ]; then
  BASE=${BASE:-localhost/implant-base:bookworm-egl}
  if ! "$ENGINE" image exists "$BASE" 2>/dev/null && ! "$ENGINE" image inspect "$BASE" >/dev/null 2>&1; then
    say "base image $BASE from a Debian 12 root (debootstrap)"
    command -v debootstrap >/dev/null || { echo "container-check: --local-base needs debootstrap (apt-get install debootstrap)" >&2; exit 2; }
    root="$WORK/root"
    debootstrap --variant=minbase --include=python3,python3-venv,python3-dev,gcc,g++,cmake,make,git,ca-certificates,libegl1,libegl-mesa0,libgl1-mesa-dri \
      bookworm "$root" >"$WORK/debootstrap.log" 2>&1 || { tail -20 "$WORK/debootstrap.log"; exit 1; }
    # The build's pip must trust what this machine trusts (a proxy's certificate, say): its CA bundle, never committed.
    cp /etc/ssl/certs/ca-certificates.crt "$root/etc/ssl/certs/ca-certificates.crt"
    tar -C "$root" -c . | "$ENGINE" import - "$BASE" >/dev/null
    rm -rf "$root"
  fi
fi
BASE=${BASE:-docker.io/library/python:3.11-bookworm}

build_args=(--build-arg "BASE=$BASE" --build-arg "IMPLANT_COMMIT=$(git rev-parse HEAD 2>/dev/null || echo unknown)")
mounts=()
if [ -n "${WHEELS:-}" ]; then
  mounts=(--volume "$WHEELS:/wheels:ro")
  build_args+=(--build-arg "PIP_FIND_LINKS=/wheels")
fi
network=()
[ "$ENGINE" = podman ] && network=(--network host)

# A build needs room for its layers and, while it commits one, a second copy in the engine's temp folder.
need_gb=${NEED_GB:-8}
store=$("$ENGINE" info --format '{{.Store.GraphRoot}}' 2>/dev/null || echo /var/lib/docker)
for dir in "$store" "${TMPDIR:-/var/tmp}"; do
  [ -d "$dir" ] || continue
  free_gb=$(df --output=avail -BG "$dir" | tail -1 | tr -dc 0-9)
  if [ "$free_gb" -lt "$need_gb" ]; then
    echo "container-check: $dir has ${free_gb} GB free, the two builds need about ${need_gb} GB" \
      "(\`$ENGINE image prune\` removes old untagged builds)" >&2
    exit 1
  fi
done

declare -A size built
for target in runtime full; do
  say "build $target (FROM $BASE)"
  start=$(date +%s)
  previous=$("$ENGINE" image inspect --format '{{.Id}}' "localhost/implant:$target" 2>/dev/null || true)
  "$ENGINE" build "${network[@]}" "${mounts[@]}" "${build_args[@]}" -f docker/Dockerfile --target "$target" \
    -t "localhost/implant:$target" . >"$WORK/build-$target.log" 2>&1 || { tail -30 "$WORK/build-$target.log"; exit 1; }
  built[$target]=$(elapsed "$start")
  # The tag moved to the new build: the old image is left untagged, so remove it rather than let runs pile up.
  current=$("$ENGINE" image inspect --format '{{.Id}}' "localhost/implant:$target")
  if [ -n "$previous" ] && [ "$previous" != "$current" ]; then
    "$ENGINE" rmi "$previous" >/dev/null 2>&1 || true
  fi
  size[$target]=$("$ENGINE" image inspect --format '{{.Size}}' "localhost/implant:$target")
  echo "built localhost/implant:$target in ${built[$target]} s: $(( size[$target] / 1000000 )) MB"
done

run=("$ENGINE" run --rm --network host --ipc host -e "ROS_DOMAIN_ID=$DOMAIN_ID")
say "every entrypoint command answers --help"
for command in sim planner perturbation recorder stack bag; do
  "${run[@]}" localhost/implant:runtime "$command" --help >/dev/null || { echo "runtime: $command --help failed" >&2; exit 1; }
done
for command in train eval stack; do
  "${run[@]}" localhost/implant:full "$command" --help >/dev/null || { echo "full: $command --help failed" >&2; exit 1; }
done
if "${run[@]}" localhost/implant:runtime train --help >/dev/null 2>&1; then
  echo "the runtime image must not have training" >&2; exit 1
fi
if "${run[@]}" --entrypoint /home/implant/implant/.venv/bin/python localhost/implant:runtime -c "import torch" 2>/dev/null; then
  echo "the runtime image must not have torch" >&2; exit 1
fi
echo "ok: sim planner perturbation recorder stack bag (runtime), train eval stack (full); no torch in runtime"

[ -x .venv/bin/implant-bag ] || bash scripts/setup.sh runtime >/dev/null
report() {  # the host reads a recording written in a container
  local bag
  bag=$(ls -d "$1"/*/run.mcap | head -1)
  .venv/bin/implant-bag report "$bag" | sed 's/^/  host: /'
  [ -s "$(dirname "$bag")/report/report.json" ] || { echo "no report for $bag" >&2; exit 1; }
}

say "the main job in the runtime image ($STEPS steps), the run folder on a host volume"
runs="$WORK/runs"; mkdir -p "$runs"; chown 1000:1000 "$runs" 2>/dev/null || chmod 777 "$runs"
start=$(date +%s)
"${run[@]}" -v "$runs:/home/implant/runs" localhost/implant:runtime stack --no-progress --steps "$STEPS" | tail -4
main_s=$(elapsed "$start")
report "$runs"

say "MuJoCo's renderer in the runtime image (EGL, no display)"
bag=$(cd "$runs" && ls -d */run.mcap | head -1)
rendered=$("${run[@]}" -v "$runs:/home/implant/runs" localhost/implant:runtime bag render "/home/implant/runs/$bag" \
  --out /home/implant/runs/render.gif --view mujoco --every 10 --no-progress) \
  || { echo "implant-bag render --view mujoco failed in the runtime image" >&2; exit 1; }
echo "  $rendered"
case "$rendered" in *"mujoco (egl) view"*|*"mujoco (osmesa) view"*) ;; *) echo "no MuJoCo view in the image" >&2; exit 1 ;; esac

say "compose: four node services and the one-shot run service ($STEPS steps)"
if [ "$ENGINE" = podman ]; then
  compose=(podman-compose --podman-run-args=--ipc=host)  # podman-compose leaves out `ipc: host`
  if ! command -v podman-compose >/dev/null; then
    [ -x .venv-tools/bin/podman-compose ] || { python3 -m venv .venv-tools && .venv-tools/bin/pip install -q podman-compose==1.6.0 2>/dev/null; }
    compose=(.venv-tools/bin/podman-compose --podman-run-args=--ipc=host)
  fi
else
  compose=(docker compose)
fi
cruns="$WORK/compose-runs"; mkdir -p "$cruns"; chown 1000:1000 "$cruns" 2>/dev/null || chmod 777 "$cruns"
export IMPLANT_RUNS="$cruns" IMPLANT_STEPS="$STEPS" ROS_DOMAIN_ID="$DOMAIN_ID"
start=$(date +%s)
"${compose[@]}" -f docker/compose.yaml up --abort-on-container-exit --exit-code-from run >"$WORK/compose.log" 2>&1 \
  || { tail -30 "$WORK/compose.log"; echo "compose stack failed" >&2; exit 1; }
compose_s=$(elapsed "$start")
"${compose[@]}" -f docker/compose.yaml down >/dev/null 2>&1 || true
grep -E "episode [0-9]+: return" "$WORK/compose.log" | sed 's/^.*| *//' | head -3
report "$cruns"

say "compose: a node that dies mid-run fails the stack"
fruns="$WORK/failing-runs"; mkdir -p "$fruns"; chown 1000:1000 "$fruns" 2>/dev/null || chmod 777 "$fruns"
export IMPLANT_RUNS="$fruns" IMPLANT_STEPS=100000
"${compose[@]}" -f docker/compose.yaml up --abort-on-container-exit --exit-code-from run >"$WORK/compose-fail.log" 2>&1 &
up=$!
for _ in $(seq 600); do ls "$fruns"/*/run.mcap >/dev/null 2>&1 && break; sleep 0.2; done
sleep 2
planner=$("$ENGINE" ps --format '{{.Names}}' | grep -E 'planner' | head -1)
"$ENGINE" kill "$planner" >/dev/null
if wait "$up"; then echo "the stack exited 0 although its planner was killed" >&2; exit 1; fi
"${compose[@]}" -f docker/compose.yaml down >/dev/null 2>&1 || true
grep -m1 "failed\|exited\|gone" "$WORK/compose-fail.log" | sed 's/^.*| *//'

say "summary"
printf 'image localhost/implant:runtime  %5d MB  built in %4d s\n' $(( size[runtime] / 1000000 )) "${built[runtime]}"
printf 'image localhost/implant:full     %5d MB  built in %4d s\n' $(( size[full] / 1000000 )) "${built[full]}"
printf 'main job in the runtime image    %4d s\ncompose stack to the end         %4d s\n' "$main_s" "$compose_s"
echo "container-check: ok (logs in $WORK)"
