"""Decentralized excitation controllers: AEC (the paper's eq. 17), RNC baseline, none."""
