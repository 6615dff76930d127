import streamlit as st
st.title("Query")
