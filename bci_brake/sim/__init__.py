"""The simulated emergency-braking cohort (``bci-brake simulate``, :func:`bci_brake.simulate`).

:mod:`.scenario` draws the drive (stimuli, reaction times, pedals, the simulator's frame log and clock),
:mod:`.physiology` the EEG (dipolar ERP components in a spherical head, background EEG, artifacts),
:mod:`.bids_writer` writes the BIDS dataset and :mod:`.cohort` ties them together per subject, in parallel.
"""

from .bids_writer import GENERATOR_NAME, is_simulated_dataset
from .cohort import simulate

__all__ = ["GENERATOR_NAME", "is_simulated_dataset", "simulate"]
