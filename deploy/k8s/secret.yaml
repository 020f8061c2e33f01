# Secrets of ems-cloud and the fleet: bearer tokens per role and the database URL.
# Replace every value before applying (e.g. `openssl rand -hex 32` per token), or create the
# Secret from your own files:
#   kubectl create secret generic ems-secrets --from-literal=fleet-tokens=... \
#     --from-literal=admin-tokens=... --from-literal=viewer-tokens=... \
#     --from-literal=fleet-token=... --from-literal=database-url=postgres://...
# Replicas share one PostgreSQL database (routes, vehicle types, models, plan log, trip
# reports); an embedded SQLite file per pod would give each replica its own state.
apiVersion: v1
kind: Secret
metadata:
  name: ems-secrets
  labels:
    app.kubernetes.io/name: ems-cloud
type: Opaque
stringData:
  # Comma-separated tokens of each role (ems-cloud reads EMS_*_TOKENS).
  fleet-tokens: "REPLACE-fleet-token"
  admin-tokens: "REPLACE-admin-token"
  viewer-tokens: "REPLACE-viewer-token"
  # The one fleet token the fleet Job sends (EMS_TOKEN); one of fleet-tokens.
  fleet-token: "REPLACE-fleet-token"
  database-url: "postgres://ems:REPLACE-password@postgres.example.internal:5432/ems"
