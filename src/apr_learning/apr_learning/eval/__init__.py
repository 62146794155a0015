"""Stage 3: evaluation, the paper's metrics (F1, cPSI, BSE, FAC) on recorded episodes and the tables
and plots built from them (``evaluate``, ``metrics``, ``tables``, ``plots``)."""
