"""gflqr-cas: Genetic Fuzzy-LQR control with Pinocchio, CasADi and FMI."""

__version__ = "0.1.0"
