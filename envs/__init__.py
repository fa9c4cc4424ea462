"""The GE-21 engine, the paper's GE-21 GPS design and (later) the Gymnasium environment."""
