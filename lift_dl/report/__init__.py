"""Reports: error against run time, ablation tables and plots, montages."""
