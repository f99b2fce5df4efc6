"""The online-loop study (issue 22): agents trained while their reward model learns from
few labels (``spectator loop``), beside the offline pipeline and the oracle agent."""
