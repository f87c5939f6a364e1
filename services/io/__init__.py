"""Files: recordings, frame assembly, results, model bundles, messages, data sets, recover, import, calibration."""
