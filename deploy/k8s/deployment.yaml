# ems-cloud: planning replicas sharing one PostgreSQL store (URL and tokens from the
# Secret `ems-secrets`); scaling out is adding pods.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: ems-cloud
  labels:
    app.kubernetes.io/name: ems-cloud
spec:
  replicas: 2
  selector:
    matchLabels:
      app.kubernetes.io/name: ems-cloud
  template:
    metadata:
      labels:
        app.kubernetes.io/name: ems-cloud
    spec:
      # Longer than the request deadline (EMS_REQUEST_TIMEOUT_MS = 10 s) and the drain
      # (EMS_SHUTDOWN_GRACE_S = 20 s), so in-flight plans finish after SIGTERM.
      terminationGracePeriodSeconds: 30
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
      containers:
        - name: ems-cloud
          image: ems-cloud:latest
          imagePullPolicy: IfNotPresent
          # The image is the binary and its libraries only; nothing on its root filesystem is
          # written (state is in PostgreSQL, scratch files in the /tmp emptyDir).
          securityContext:
            readOnlyRootFilesystem: true
            allowPrivilegeEscalation: false
            capabilities:
              drop: ["ALL"]
          ports:
            - name: http
              containerPort: 8080
          env:
            - name: EMS_BIND
              value: "0.0.0.0:8080"
            - name: EMS_ROUTES_DIR
              value: /etc/ems/routes
            - name: EMS_CACHE_MB
              value: "512"
            - name: EMS_QUEUE_BOUND
              value: "32"
            - name: EMS_REQUEST_TIMEOUT_MS
              value: "10000"
            - name: EMS_PLANNING
              value: shared
            - name: EMS_SHUTDOWN_GRACE_S
              value: "20"
            - name: EMS_LOG_FORMAT
              value: json
            - name: EMS_DATABASE_URL
              valueFrom:
                secretKeyRef:
                  name: ems-secrets
                  key: database-url
            - name: EMS_FLEET_TOKENS
              valueFrom:
                secretKeyRef:
                  name: ems-secrets
                  key: fleet-tokens
            - name: EMS_ADMIN_TOKENS
              valueFrom:
                secretKeyRef:
                  name: ems-secrets
                  key: admin-tokens
            - name: EMS_VIEWER_TOKENS
              valueFrom:
                secretKeyRef:
                  name: ems-secrets
                  key: viewer-tokens
          readinessProbe:
            httpGet:
              path: /readyz
              port: http
            periodSeconds: 5
            failureThreshold: 2
          livenessProbe:
            httpGet:
              path: /healthz
              port: http
            initialDelaySeconds: 10
            periodSeconds: 10
          resources:
            requests:
              cpu: "1"
              memory: 512Mi
            limits:
              cpu: "2"
              memory: 1Gi
          volumeMounts:
            - name: routes
              mountPath: /etc/ems/routes
              readOnly: true
            - name: tmp
              mountPath: /tmp
      volumes:
        - name: routes
          configMap:
            name: ems-routes
        - name: tmp
          emptyDir: {}
