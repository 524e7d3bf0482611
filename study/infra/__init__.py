"""What every layer above ``models`` needs and no study logic: output folders and the one
check of every ``--out`` (:mod:`.output`), the gains-file merge (:mod:`.gainsfile`),
SIGINT/SIGTERM (:mod:`.signals`), worker processes (:mod:`.forking`), provenance, measured
records, the user's files and console tables."""
