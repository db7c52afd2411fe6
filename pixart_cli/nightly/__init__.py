"""The nightly stage: unattended recalibration with gates (:mod:`.stage`), its store (:mod:`.store`) and drift check (:mod:`.drift`)."""
