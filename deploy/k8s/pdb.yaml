apiVersion: policy/v1
kind: PodDisruptionBudget
metadata:
  name: ems-cloud
spec:
  minAvailable: 1
  selector:
    matchLabels:
      app.kubernetes.io/name: ems-cloud
