#!/usr/bin/env bash
# A file larger than what one GPU call carries (64 MiB with the working tree, e.g. warp-lang's
# 142 MiB wheel for env.physics=warp, docs/env.md), carried over several calls to one warm
# machine: split here, each call takes one part there, the last joins and checks them.
#
#   tools/gpu_parts.sh split FILE DIR [MIB]   # here: DIR/1, DIR/2, ... each holding one part of
#                                             # at most MIB MiB (default 36) and the whole file's
#                                             # sha256 and part count; DIR is added to
#                                             # .git/info/exclude (carried, never committed)
#   tools/gpu_parts.sh take PART_DIR STORE    # there, in call K with carry ["DIR/K"]: its part
#                                             # into STORE (e.g. /tmp/parts, kept while warm)
#   tools/gpu_parts.sh join STORE OUT_DIR     # there, once every part is in: OUT_DIR/<name>,
#                                             # its sha256 checked
#
# A call carries the working tree as well: with `.whl` (37 MiB) nothing else fits, so the parts
# go in calls of their own, each a few seconds (docs/training.md, the next hold). Exit status:
# 0; 2 bad arguments or a part missing; 1 the joined file's checksum differs. One line on stderr.
set -u
die() { echo "gpu_parts: $2" >&2; exit "$1"; }
mode=${1:-}
case $mode in
  split)
    file=${2:-}; dir=${3:-}; mib=${4:-36}
    [ -f "$file" ] || die 2 "split: FILE='$file' is not a file"
    [ -s "$file" ] || die 2 "split: FILE='$file' is empty"
    [ -n "$dir" ] || die 2 "split: name DIR, the folder of the parts"
    [[ $mib =~ ^[1-9][0-9]*$ ]] && [ "$mib" -le 60 ] ||
      die 2 "split: MIB='$mib'; allowed: a whole number 1 .. 60"
    name=$(basename "$file")
    [ -e "$dir" ] && die 2 "split: DIR='$dir' exists; remove it or name another"
    mkdir -p "$dir/.split"
    split -b "${mib}M" -d -a 3 "$file" "$dir/.split/$name.part."
    parts=("$dir"/.split/*)
    sum=$(sha256sum "$file" | cut -d' ' -f1)
    k=0
    for part in "${parts[@]}"; do
      k=$((k + 1)); mkdir -p "$dir/$k"; mv "$part" "$dir/$k/"
      printf '%s  %s\n' "$sum" "$name" > "$dir/$k/$name.sha256"
      echo "${#parts[@]}" > "$dir/$k/$name.parts"
    done
    rmdir "$dir/.split"
    # DIR inside a checkout: ignored there (its info/exclude, also from a worktree)
    top=$(cd "$dir" && git rev-parse --show-toplevel 2>/dev/null) &&
      exclude=$(cd "$dir" && git rev-parse --path-format=absolute --git-common-dir)/info/exclude &&
      rel=$(realpath --relative-to="$top" "$dir") && {
        grep -qxF "/$rel/" "$exclude" 2>/dev/null || echo "/$rel/" >> "$exclude"; }
    echo "$name: $k parts of at most $mib MiB in $dir/1 .. $dir/$k (sha256 $sum)"
    ;;
  take)
    part_dir=${2:-}; store=${3:-}
    [ -d "$part_dir" ] || die 2 "take: PART_DIR='$part_dir' is not a folder (name it in carry)"
    [ -n "$store" ] || die 2 "take: name STORE, the folder the parts gather in"
    mkdir -p "$store" && cp "$part_dir"/* "$store/" || die 2 "take: cannot copy into '$store'"
    for part in "$part_dir"/*.part.*; do echo "took $(basename "$part") into $store"; done
    ;;
  join)
    store=${2:-}; out=${3:-}
    [ -d "$store" ] || die 2 "join: STORE='$store' is not a folder"
    [ -n "$out" ] || die 2 "join: name OUT_DIR, the folder of the joined file"
    shopt -s nullglob
    sums=("$store"/*.sha256)
    [ ${#sums[@]} -gt 0 ] || die 2 "join: no part in '$store' (take them first)"
    [ ${#sums[@]} -eq 1 ] || die 2 "join: '$store' holds the parts of ${#sums[@]} files; one a STORE"
    name=$(basename "${sums[0]}" .sha256)
    want=$(cat "$store/$name.parts" 2>/dev/null)
    [[ $want =~ ^[1-9][0-9]*$ ]] || die 2 "join: '$store/$name.parts' is missing or not a count"
    have=$(find "$store" -maxdepth 1 -name "$name.part.*" | wc -l)
    [ "$have" -eq "$want" ] || die 2 "join: $have of $want parts of $name in '$store'"
    mkdir -p "$out"
    cat "$store/$name".part.* > "$out/.$name.joining"
    [ "$(sha256sum < "$out/.$name.joining" | cut -d' ' -f1)" = "$(cut -d' ' -f1 "$store/$name.sha256")" ] ||
      { rm -f "$out/.$name.joining"; die 1 "join: $name's sha256 differs from the split's (a part damaged)"; }
    mv "$out/.$name.joining" "$out/$name"
    echo "$out/$name: $want parts joined, sha256 matches"
    ;;
  -h|--help)
    echo "usage: tools/gpu_parts.sh split FILE DIR [MIB] | take PART_DIR STORE | join STORE OUT_DIR"
    sed -n '2,/^set -u/p' "$0" | grep '^#' | sed 's/^# \{0,1\}//'
    ;;
  *)
    die 2 "mode='$mode'; allowed: split, take, join (--help: usage)"
    ;;
esac
