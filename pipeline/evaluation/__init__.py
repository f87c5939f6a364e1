"""Evaluation on labelled images: metrics (§4.2), the Table 4-2 protocol, block features and classifiers, the CNN."""
