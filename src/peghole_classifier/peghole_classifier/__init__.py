"""HMM reaction classification (GMM emissions, BIC), threshold model, online windowed scorer; classifier node."""
