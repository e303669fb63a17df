#!/bin/sh
# Seeds 10-29 of TRANS-AM and "w/o adaptive agg." on the four Table II settings where the
# two differed most over seeds 0-9 (|difference of the censored means|: 3.3, then a tie of
# three at 1.7).
set -e
# B: the transam binary (Table II's, dfe2d30); S: the sources/ directory of the Table II run;
# X: where the sessions go (analyze.py reads them from DIR/extra, DIR the Table II run).
B=${B:?set B to the transam binary}
S=${S:?set S to the sources/ directory of the Table II run}
X=${X:?set X to the output directory, DIR/extra for the Table II run DIR}
for setting in "m06_m03 0.0" "m06_m03 0.3" "m06_m03 0.6" "m06_p06 0.9"; do
  set -- $setting
  case $1 in
    m06_m03) src=$S/sim-m06.safetensors,$S/sim-m03.safetensors ;;
    m06_p06) src=$S/sim-m06.safetensors,$S/sim-p06.safetensors ;;
  esac
  t=$(python3 -c "print(('%+.1f' % $2).replace('+','p').replace('-','m').replace('.',''))")
  for method in transam mean-agg; do
    $B run --method $method --phi $2 --sources $src --first-seed 10 --seeds 20 --threads 2 \
      --out $X/$method-$1-t$t
  done
done
