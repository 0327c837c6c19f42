"""The GQN localizers' networks (appendix B): representation and key CNNs, the patch dictionary and its
attention, the DRAW generator, and the localization network."""
