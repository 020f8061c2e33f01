apiVersion: v1
kind: Service
metadata:
  name: ems-cloud
  labels:
    app.kubernetes.io/name: ems-cloud
spec:
  selector:
    app.kubernetes.io/name: ems-cloud
  ports:
    - name: http
      port: 80
      targetPort: http
