# A virtual fleet run against the ems-cloud Service; its JSON report is the Job's log.
apiVersion: batch/v1
kind: Job
metadata:
  name: ems-fleet
spec:
  backoffLimit: 0
  template:
    metadata:
      labels:
        app.kubernetes.io/name: ems-fleet
    spec:
      restartPolicy: Never
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
      containers:
        - name: ems-bus
          image: ems-bus:latest
          imagePullPolicy: IfNotPresent
          args: ["--json"]
          env:
            - name: EMS_SERVER
              value: "http://ems-cloud:80"
            - name: EMS_BUSES
              value: "1000"
            - name: EMS_TIME_SCALE
              value: "10"
            - name: EMS_DURATION_S
              value: "600"
            - name: EMS_HEALTH_BIND
              value: "0.0.0.0:9090"
            - name: EMS_TOKEN
              valueFrom:
                secretKeyRef:
                  name: ems-secrets
                  key: fleet-token
          resources:
            requests:
              cpu: 500m
              memory: 256Mi
            limits:
              cpu: "1"
              memory: 512Mi
