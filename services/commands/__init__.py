"""What a user runs that is not a streaming service: demo/up, service, eval, bench, results, tools."""
