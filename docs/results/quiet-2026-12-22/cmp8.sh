#!/bin/bash
# Compare the first eight columns of every setting's episodes.csv with the committed run's.
new=$1; old=$2; same=0; diff=0
for f in $old/runs/*/episodes.csv; do
  s=$(basename $(dirname $f))
  if cmp -s <(cut -d, -f1-8 $new/runs/$s/episodes.csv) <(cut -d, -f1-8 $f); then same=$((same+1)); else diff=$((diff+1)); echo "differs: $s"; fi
done
echo "settings whose episodes.csv (first eight columns) are byte-identical: $same; different: $diff"
