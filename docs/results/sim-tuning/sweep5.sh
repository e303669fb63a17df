for c in "$@"; do transam sim difficulty --seeds 5 --threads 1 --config $c.json > $c.out 2> $c.err; done
