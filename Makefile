# Shorthands for the two scripts the README documents.
.PHONY: run test openapi
run:
	bash scripts/serve.sh
test:
	bash scripts/test.sh
openapi:
	bash scripts/bootstrap.sh && .venv/bin/ssao-service openapi
