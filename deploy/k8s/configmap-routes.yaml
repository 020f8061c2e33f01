# Route speed profiles served by ems-cloud (mounted at /etc/ems/routes; NAME.csv becomes route NAME).
apiVersion: v1
kind: ConfigMap
metadata:
  name: ems-routes
  labels:
    app.kubernetes.io/name: ems-cloud
data:
  demo-loop.csv: |
    time_s,speed_mps
    0,0
    10,0
    25,10.5
    80,10.5
    95,0
    120,0
    135,8.0
    170,8.0
    182,0
    200,0
