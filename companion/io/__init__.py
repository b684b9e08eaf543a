"""Log readers for replay that treat every byte as hostile (DataFlash, ULog)."""
