# Sourced by every GPU stage script: the environment of a run on the GPU host (no package index there).
# The machine has jax/flax/optax/orbax but no registry: the pinned MuJoCo stack (mujoco 4.2.0,
# mujoco-mjx 4.2.0, warp-lang 1.20.1) comes from tools/gpu_host/stage3.sh, which packs
# ../shared/gpu/stage-mjx.sh's wheels into parts .gpu3/p1 .. .gpu3/pN that each fit one call
# beside the working tree, and tinygp/trimesh as wheels (.whl).
set -uo pipefail
export W=${W:-/tmp/jt}                  # survives between calls while the machine stays warm
export PYTHONPATH=/tmp/site:.:${PYTHONPATH:-}
export XLA_PYTHON_CLIENT_PREALLOCATE=false PYTHONUNBUFFERED=1
# JAX's persistent compilation cache beside the run: a follow-up call on the warm machine
# reuses the previous call's compiled programs instead of compiling them again.
export JAX_COMPILATION_CACHE_DIR=${JAX_COMPILATION_CACHE_DIR:-$W/jaxcache}
# Warp's kernel cache in a known place, so a run can pack it ($OUT/warpcache.tgz) and a fresh
# machine can start from it (carried as .wcache/warpcache.tgz) instead of compiling for minutes.
export WARP_CACHE_PATH=/tmp/warpcache
if [[ ! -d $WARP_CACHE_PATH && -f .wcache/warpcache.tgz ]]; then mkdir -p /tmp && tar -xzf .wcache/warpcache.tgz -C /tmp; fi
unset MUJOCO_GL   # no libEGL on the image: mujoco must not try to load it at import
mkdir -p "$W" "${OUT:-/tmp/out}"
# Any call may carry one MuJoCo part beside its own work (e.g. the paper run's calls carry
# .gpu3/p1, then .gpu3/p2, then .gpu3/p3): every piece seen is kept in /tmp/gpu-parts, and the
# call that carries the part with install.sh (the last) installs the stack into /tmp/site.
# A /tmp/site holding another stack (a warm machine staged with 3.17) is replaced, or refused.
# MJX_OPTIONAL=1 (the paper run, which does not simulate) goes on without it when parts are missing.
JT_STACK="mujoco-4.2.0 mjx-4.2.0 warp-1.20.1"   # what pyproject.toml pins; stage3.sh stamps it
for part in .gpu3/p*; do
  if compgen -G "$part/piece.*" >/dev/null; then mkdir -p /tmp/gpu-parts && cp "$part"/piece.* /tmp/gpu-parts/; fi
done
if [[ ! -f /tmp/site/.jaxtouch-mjx || $(cat /tmp/site/.jaxtouch-mjx) != "$JT_STACK" ]]; then
  installer=$(compgen -G ".gpu3/p*/install.sh" | head -1 || true)
  if [[ -n $installer ]]; then   # it empties /tmp/site first: the wheels below go in again
    rm -f /tmp/site/.jaxtouch-wheels
    if ! bash "$installer"; then
      if [[ ${MJX_OPTIONAL:-0} == 1 ]]; then echo "env.sh: MuJoCo/MJX/Warp not installed; going on without them" >&2
      else exit 3; fi
    fi
  elif [[ -f /tmp/site/.jaxtouch-mjx && ${MJX_OPTIONAL:-0} != 1 ]]; then
    echo "env.sh: /tmp/site holds $(cat /tmp/site/.jaxtouch-mjx), not $JT_STACK: carry the .gpu3 parts of tools/gpu_host/stage3.sh" >&2
    exit 3
  fi
fi
if [[ ! -f /tmp/site/.jaxtouch-wheels ]] && compgen -G ".whl/*.whl" >/dev/null; then
  python3 -m pip install -q --no-index --no-deps --no-compile --no-cache-dir --target /tmp/site .whl/*.whl || exit 3
  touch /tmp/site/.jaxtouch-wheels
fi
jt() { python3 -m jaxtouch "$@"; }
stamp() { echo "[$(date +%T)] $*"; }
# tgz NAME ARGS...: `tar -czf` ARGS into $OUT/NAME.tgz atomically (a half-written archive never
# comes back), one archive at a time across a stage's background jobs.
tgz() { local name=$1; shift; ( flock 9; tar -czf "$OUT/.$name.tgz" "$@" && mv "$OUT/.$name.tgz" "$OUT/$name.tgz" ) 9> "$W/pack.lock"; }
