# The LSTM column of the comparison table: the same inputs, heads and losses, the Transformer encoder
# replaced by n_layer (3) unidirectional LSTM layers of width d_model (64) (lstm_decoder.py).
arch = "lstm"
