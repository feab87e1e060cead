"""The integrity monitor: matching, the 48x4 statistical features, the MLP, the SVM and threshold baselines."""
