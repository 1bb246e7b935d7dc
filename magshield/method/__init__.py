"""The MagShield method and its peers. Never imports ``magshield.sim``: it runs on real data."""
