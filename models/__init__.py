"""Learning and estimation: localizers, aggregation, evaluation."""
