#!/usr/bin/env bash
# Bounded fuzzing of the Exo-H3 codec and the suit's UDP datagram (fuzz/): builds the cargo-fuzz targets
# on the stable toolchain and runs each over its corpus in fuzz/corpus/.
#
#   scripts/fuzz.sh                    every target, FUZZ_SECONDS in total (CI)
#   scripts/fuzz.sh decode_frame       one target
#   FUZZ_SECONDS=3600 scripts/fuzz.sh --merge
#                                      a long local run that keeps what it
#                                      learnt: fuzz/corpus/<target>/ becomes
#                                      the seeds plus a minimal covering set
#
# Environment:
#   FUZZ_SECONDS      total run time split evenly across targets (default 60)
#   FUZZ_SANITIZER    none (default: the codec is safe Rust, and it builds and
#                     runs faster) or address (what cargo-fuzz uses by default)
#   FUZZ_ARGS         extra libFuzzer options, e.g. "-jobs=2 -workers=2"
#
# Without --merge the repo corpus is only read: the fuzzer works on a temporary
# copy, so a CI run never writes into the repository. A crash fails the script
# and names the input, kept under fuzz/artifacts/<target>/.
set -euo pipefail
cd "$(dirname "$0")/.."

targets=()
merge=0
for arg in "$@"; do
    case "$arg" in
        --merge) merge=1 ;;
        -h | --help)
            sed -n '2,20p' "$0" | sed 's/^# \{0,1\}//'
            exit 0
            ;;
        -*)
            echo "error: unknown option $arg: use --merge, --help or target names" >&2
            exit 2
            ;;
        *) targets+=("$arg") ;;
    esac
done
all_targets=(decode_frame encode_command udp_datagram)
[ ${#targets[@]} -eq 0 ] && targets=("${all_targets[@]}")
for t in "${targets[@]}"; do
    if [ ! -f "fuzz/fuzz_targets/$t.rs" ]; then
        echo "error: no fuzz target $t: choose one of ${all_targets[*]}" >&2
        exit 2
    fi
done

seconds=${FUZZ_SECONDS:-60}
sanitizer=${FUZZ_SANITIZER:-none}
# shellcheck disable=SC2206 # word splitting is the point: one option each
extra=(${FUZZ_ARGS:-})
if ! [[ "$seconds" =~ ^[0-9]+$ ]] || [ "$seconds" -lt ${#targets[@]} ]; then
    echo "error: FUZZ_SECONDS=$seconds is not a whole number of seconds >= ${#targets[@]} (one per target): set e.g. FUZZ_SECONDS=60" >&2
    exit 2
fi
per_target=$((seconds / ${#targets[@]}))

if ! cargo fuzz --version >/dev/null 2>&1; then
    echo "fuzz: installing cargo-fuzz from crates.io" >&2
    cargo install cargo-fuzz --locked
fi

# cargo-fuzz passes nightly-only flags (-Zsanitizer, sancov options) to rustc;
# RUSTC_BOOTSTRAP lets the stable compiler accept them, so no nightly is needed.
export RUSTC_BOOTSTRAP=1
fuzz=(cargo +stable fuzz)
if ! rustup run stable rustc --version >/dev/null 2>&1; then
    fuzz=(cargo fuzz)
fi
# Debug assertions and overflow checks are on (cargo-fuzz's release default).
build_flags=(--sanitizer "$sanitizer")
root=$PWD

echo "== fuzz: format"
cargo fmt --manifest-path fuzz/Cargo.toml -- --check
echo "== fuzz: build (${build_flags[*]})"
"${fuzz[@]}" build "${build_flags[@]}"

work=$(mktemp -d "${TMPDIR:-/tmp}/tandem-fuzz.XXXXXX")
trap 'rm -rf "$work"' EXIT

failed=0
for t in "${targets[@]}"; do
    corpus="fuzz/corpus/$t"
    artifacts="fuzz/artifacts/$t"
    mkdir -p "$corpus" "$artifacts" "$work/$t"
    cp -R "$corpus/." "$work/$t/"
    echo "== fuzz: $t for ${per_target}s over $(find "$corpus" -type f | wc -l) corpus inputs"
    # libFuzzer writes new inputs into the first corpus directory: the copy.
    # -timeout: one input taking 10 s is a hang, not noise.
    set +e
    "${fuzz[@]}" run "${build_flags[@]}" "$t" "$work/$t" -- \
        -max_total_time="$per_target" -timeout=10 -rss_limit_mb=2048 \
        -artifact_prefix="$root/$artifacts/" "${extra[@]}" >"$work/$t.log" 2>&1
    rc=$?
    set -e
    grep -E "^Done [0-9]+ runs" "$work/$t.log" | tail -n 1 || true
    if [ "$rc" -ne 0 ]; then
        failed=1
        # The panic or sanitizer report, then libFuzzer's and cargo-fuzz's summary.
        grep -E -m 2 -A 3 "panicked at|==[0-9]+== ?ERROR" "$work/$t.log" >&2 || tail -n 40 "$work/$t.log" >&2
        grep -E "^(SUMMARY|MS:|artifact_prefix|Failing input|Output of)" "$work/$t.log" >&2 || true
        input=$(sed -n 's/.*Test unit written to \(.*\)$/\1/p' "$work/$t.log" | tail -n 1)
        [ -n "$input" ] || input="$root/$artifacts/$(ls -t "$artifacts" 2>/dev/null | head -n 1)"
        echo "error: fuzz target $t failed (exit $rc), input kept at $input: reproduce with RUSTC_BOOTSTRAP=1 cargo fuzz run --sanitizer $sanitizer $t $input" >&2
        continue
    fi
    if [ "$merge" = 1 ]; then
        # The corpus is rebuilt each time: the seeds, plus the fewest (and
        # smallest) inputs of the old corpus and this run that cover every
        # edge the seeds miss. Edges only (no hit counters, no value
        # profile) keeps it to a few hundred small files; a run regrows the
        # rest in seconds. Built beside the corpus, swapped in on success.
        merged="$work/$t.merged"
        mkdir -p "$merged"
        find "$corpus" -maxdepth 1 -name 'seed-*' -exec cp {} "$merged/" \;
        "${fuzz[@]}" run "${build_flags[@]}" "$t" "$merged" "$corpus" "$work/$t" -- \
            -merge=1 -use_counters=0 -use_value_profile=0 \
            >"$work/$t.merge.log" 2>&1 || {
            tail -n 30 "$work/$t.merge.log" >&2
            echo "error: merging the corpus of $t failed; the repo corpus is unchanged" >&2
            exit 1
        }
        rm -rf "$corpus"
        mv "$merged" "$corpus"
        echo "fuzz: $corpus now $(find "$corpus" -type f | wc -l) inputs, $(du -sb "$corpus" | cut -f1) bytes"
    fi
done

if [ "$failed" -ne 0 ]; then
    exit 1
fi
echo "== fuzz: no crash"
