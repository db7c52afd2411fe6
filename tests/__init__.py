"""pixart_cli test suite."""
