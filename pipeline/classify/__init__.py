"""The classifiers: MoG (§2.2) and its fast evaluator, discriminative classifiers, fusion (§3), the trained set."""
