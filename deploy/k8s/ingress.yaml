# Route affinity through ingress-nginx: the plans of one route go to one pod while it is ready,
# so each replica solves and holds the value tables of its share of the routes only.
#
# The bus asks `POST /v1/routes/{route_id}/plan`; the first Ingress sends those requests to the
# Service `ems-cloud-plans` hashed on the path (`upstream-hash-by: "$uri"`: ingress-nginx hashes
# consistently, so only ~1/N of the routes move when a pod joins or leaves — the HPA's scaling
# included). A request whose connection fails or times out is retried on another pod
# (`proxy-next-upstream`, POST included: a plan is idempotent, the same state gives the same
# plan). Everything else (older clients' `/v1/plan`, trips, routes, /metrics) goes round robin
# through the second Ingress to the Service `ems-cloud`. Replace the host with yours.
apiVersion: v1
kind: Service
metadata:
  name: ems-cloud-plans
  labels:
    app.kubernetes.io/name: ems-cloud
spec:
  # Its own Service (same pods) so that ingress-nginx keeps the hashed upstream apart from the
  # round-robin one.
  selector:
    app.kubernetes.io/name: ems-cloud
  ports:
    - name: http
      port: 80
      targetPort: http
---
apiVersion: networking.k8s.io/v1
kind: Ingress
metadata:
  name: ems-cloud-plans
  labels:
    app.kubernetes.io/name: ems-cloud
  annotations:
    nginx.ingress.kubernetes.io/use-regex: "true"
    nginx.ingress.kubernetes.io/upstream-hash-by: "$uri"
    nginx.ingress.kubernetes.io/proxy-next-upstream: "error timeout non_idempotent"
    nginx.ingress.kubernetes.io/proxy-next-upstream-tries: "3"
    # Longer than the service's request deadline (EMS_REQUEST_TIMEOUT_MS = 10 s).
    nginx.ingress.kubernetes.io/proxy-read-timeout: "15"
spec:
  ingressClassName: nginx
  rules:
    - host: ems.example.internal
      http:
        paths:
          - path: /v1/routes/[^/]+/plan
            pathType: ImplementationSpecific
            backend:
              service:
                name: ems-cloud-plans
                port:
                  name: http
---
apiVersion: networking.k8s.io/v1
kind: Ingress
metadata:
  name: ems-cloud
  labels:
    app.kubernetes.io/name: ems-cloud
  annotations:
    nginx.ingress.kubernetes.io/proxy-next-upstream: "error timeout"
    nginx.ingress.kubernetes.io/proxy-read-timeout: "15"
spec:
  ingressClassName: nginx
  rules:
    - host: ems.example.internal
      http:
        paths:
          - path: /
            pathType: Prefix
            backend:
              service:
                name: ems-cloud
                port:
                  name: http
